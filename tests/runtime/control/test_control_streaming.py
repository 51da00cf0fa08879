"""Ruckig joint streaming: limits respected, waypoints passed without stopping, controlled stop, guards."""
from __future__ import annotations

import numpy as np

from vitac.runtime.control.streaming import JointStreamer

PERIOD, DT = 0.004, 1.0 / 30.0
VMAX, AMAX, JMAX = 1.0, 8.0, 80.0


def _streamer(n=3):
    return JointStreamer(PERIOD, np.full(n, VMAX), AMAX, JMAX, np.full(n, -2.0), np.full(n, 2.0))


def _follow(s, speed=0.4, steps=60):
    samples = []
    for k in range(steps):
        s.set_target(np.full(3, speed * (k + 1) * DT), np.full(3, speed), arrival_s=DT)
        for _ in range(int(round(DT / PERIOD))):
            samples.append(s.update())
    return samples


def test_stream_respects_velocity_and_acceleration_limits():
    """Every sample is within the velocity and (numerically) acceleration limits."""
    s = _streamer()
    samples = _follow(s)
    v = np.array([x.velocity for x in samples])
    a = np.array([x.acceleration for x in samples])
    assert np.abs(v).max() <= VMAX + 1e-9
    assert np.abs(a).max() <= AMAX + 1e-6


def test_velocity_feed_forward_passes_waypoints_without_stopping():
    """Tracking a 0.4 rad/s ramp of 30 Hz waypoints, the speed never drops to zero after the start-up."""
    s = _streamer()
    samples = _follow(s, speed=0.4, steps=90)
    v = np.array([x.velocity[0] for x in samples])
    steady = v[len(v) // 3:]
    assert steady.min() > 0.3 and abs(steady.mean() - 0.4) < 0.03


def test_stop_brings_every_joint_to_rest_jerk_limited():
    """stop() decelerates to zero velocity and acceleration within the limits, then holds."""
    s = _streamer()
    _follow(s, speed=0.8, steps=30)
    s.stop()
    samples = [s.update() for _ in range(200)]
    a = np.array([x.acceleration for x in samples])
    assert s.at_rest and np.abs(a).max() <= AMAX + 1e-6
    held = s.position
    for _ in range(10):
        s.update()
    np.testing.assert_allclose(s.position, held)


def test_a_missing_next_target_decelerates_instead_of_extrapolating():
    """After the target's arrival time plus hold_after_s without a new target, the stream comes to rest."""
    s = _streamer()
    _follow(s, speed=0.5, steps=20)
    for _ in range(300):
        s.update()
    assert s.at_rest and s.stopping
    assert s.position[0] < 0.5 * 21 * DT + 0.1  # did not keep going at 0.5 rad/s


def test_targets_are_clipped_inside_the_joint_limits():
    """A target past a limit is clipped and streamed to the limit, no further."""
    s = _streamer()
    used = s.set_target(np.array([5.0, -5.0, 0.0]), np.array([1.0, -1.0, 0.0]), arrival_s=0.1)
    np.testing.assert_allclose(used, [2.0, -2.0, 0.0])
    for _ in range(2000):
        x = s.update()
    assert np.all(np.abs(x.position) <= 2.0 + 1e-9)
