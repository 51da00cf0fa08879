"""What is streamed to the robot, every servo tick: TCP speed under the cap (both TCPs), joints inside their range."""
from __future__ import annotations

import time

import numpy as np
import pytest
from control_fixtures import HoldPolicy, sim_controller

from vitac.runtime.control import ControllerConfig
from vitac.runtime.control.stream_guard import braking_distance, max_velocity_within
from vitac.runtime.control.streaming import JointStreamer, streamer_limits
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.robots.command_log import CommandLog

PERIOD, DT = 0.004, 1.0 / 30.0
CAP = 0.4


def tcp_speeds(kin: YumiKinematics, q: np.ndarray, period: float = PERIOD) -> np.ndarray:
    """(ticks - 1, 2) TCP speeds [m/s] of consecutive commands (finite differences of FK), left then right."""
    p = np.array([kin.ee_pose(x) for x in q])
    return np.stack([np.linalg.norm(np.diff(p[:, 7 * i:7 * i + 3], axis=0), axis=1) / period for i in range(2)], 1)


@pytest.mark.parametrize("request_mps", [0.3, 2.0])
def test_every_streamed_command_keeps_both_tcps_under_the_cap(tmp_path, request_mps):
    """A policy asking 0.3 or 2 m/s: FK of consecutive commands sent to the robot moves <= 0.4 m/s, both TCPs."""
    c = sim_controller(tmp_path, HoldPolicy(drift=(0.0, -request_mps, 0.0)),
                       config={"max_duration_s": 1.2, "contact_lost_frames": 1000, "record": False})
    env = c.plant.env
    log = CommandLog(env.robot)
    c.plant.begin = lambda seed, label=None: (env.reset(seed), setattr(c.plant, "robot", log))
    s = c.run_episode(timeout=60)
    v = tcp_speeds(c.kin, np.array(log.sent))
    c.close()
    assert len(log.sent) > 250
    assert v.max() <= CAP * (1 + 1e-6), (f"streamed TCP speed {v.max():.3f} m/s, {int((v > CAP).sum())} of "
                                         f"{len(v)} ticks over {CAP} m/s")
    assert v[:, 1].max() > 0.9 * min(request_mps, CAP)  # it did move: the cap is not met by standing still
    if request_mps > CAP:
        assert s.timing["stream_guard"]["speed_scaled_ticks"] > 0


@pytest.mark.parametrize("request_mps", [0.3, 2.0])
def test_the_stream_never_winds_up_against_the_requested_direction(tmp_path, request_mps):
    """From rest, a request along -y moves the streamed right TCP along -y from the first tick
    (no Ruckig wind-up backing it toward the holding arm), and no streamed command comes within
    the collision margin of the other arm."""
    from vitac.runtime.kinematics.collision import CollisionModel

    c = sim_controller(tmp_path, HoldPolicy(drift=(0.0, -request_mps, 0.0)),
                       config={"max_duration_s": 0.6, "contact_lost_frames": 1000, "record": False})
    env = c.plant.env
    log = CommandLog(env.robot)
    c.plant.begin = lambda seed, label=None: (env.reset(seed), setattr(c.plant, "robot", log))
    c.run_episode(timeout=60)
    sent = np.array(log.sent)
    y = np.array([c.kin.ee_pose(q)[8] for q in sent])
    clearance = min(CollisionModel(c.kin).check(q).distance_m for q in sent[::4])
    c.close()
    assert y.max() - y[0] <= 1e-3, f"the right TCP backed {1e3 * (y.max() - y[0]):.1f} mm against the request"
    assert y[-1] < y[0] - 0.05
    assert clearance > 0.0


def test_the_servo_process_child_guards_its_stream_too():
    """The child's streamer (built from streamer_limits' spec) keeps both TCPs under the cap on its rows."""
    from vitac.runtime.control.servo_process import ServoProcess

    kin = YumiKinematics()
    cfg = ControllerConfig()
    sp = ServoProcess(**streamer_limits(kin, cfg), priority=None)
    try:
        q0 = kin.ready_posture()
        sp.reset(q0)
        sp.resume()
        rows = []
        q = q0.copy()
        step = np.zeros(14)
        step[7:11] = 0.05  # ~1.5 rad/s on four right-arm joints: far over 0.4 m/s at the TCP
        for k in range(20):
            q = q + step
            sp.set_target(q, step / DT, arrival_s=DT)
            deadline = time.monotonic() + DT
            while time.monotonic() < deadline:
                rows += sp.read_new()
        sp.stop()
        for _ in range(100):
            rows += sp.read_new()
            time.sleep(0.004)
        sp.pause()
    finally:
        sp.close()
    q_sent = np.array([r.position for r in rows if r.commanded])
    assert len(q_sent) > 50
    v = tcp_speeds(kin, q_sent)
    assert v.max() <= CAP * (1 + 1e-6) and v[:, 1].max() > 0.3


def _limit_streamer():
    n = 3
    return JointStreamer(PERIOD, np.full(n, 1.0), 8.0, 80.0, np.full(n, -2.0), np.full(n, 2.0))


@pytest.mark.parametrize("speed", [0.5, 0.9])
def test_feed_forward_toward_a_limit_never_streams_past_it(speed):
    """Targets ramping to 1.99 rad with their feed-forward (then no more targets): no tick beyond 2.0 rad."""
    s = _limit_streamer()
    s.reset(np.array([1.2, -1.2, 0.0]))
    samples = []
    x = 1.2
    while x < 1.99:
        x = min(1.99, x + speed * DT)
        s.set_target(np.array([x, -x, 0.0]), np.array([speed, -speed, 0.0]), arrival_s=DT)
        samples += [s.update() for _ in range(round(DT / PERIOD))]
    samples += [s.update() for _ in range(500)]  # the targets stop: the stream holds, then brakes
    p = np.array([x.position for x in samples])
    assert p[:, 0].max() <= 2.0 + 1e-12 and p[:, 1].min() >= -2.0 - 1e-12
    assert p[:, 0].max() > 1.85  # it went there
    assert s.stats.limit_clipped_ticks == 0  # braked before the limit, not stopped by the clip
    assert s.at_rest


def test_a_target_at_the_limit_from_full_speed_is_clipped_onto_the_limit():
    """A stream at full speed aimed at a limit it cannot brake for: the clip keeps every tick inside."""
    s = _limit_streamer()
    s.reset(np.array([1.95, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))  # 0.11 rad to brake, 0.05 left
    s.set_target(np.array([5.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), arrival_s=0.0)
    p = np.array([s.update().position for _ in range(300)])
    assert p[:, 0].max() <= 2.0 and s.stats.limit_clipped_ticks > 0


def test_the_braking_speed_inverts_the_jerk_limited_braking_distance():
    """max_velocity_within(braking_distance(v)) == v, on both branches (acceleration limit reached or not)."""
    v = np.array([0.05, 0.3, 0.8, 1.5, 3.0])
    d = braking_distance(v, 8.0, 80.0)
    np.testing.assert_allclose(max_velocity_within(d, 8.0, 80.0), v, rtol=1e-6)
    # the profile's distance, integrated numerically for one case on each branch
    for v0 in (0.3, 1.5):
        a, vel, dist, dt = 0.0, v0, 0.0, 1e-5
        amax, j = 8.0, 80.0
        while vel > 0:
            need = a * a / (2 * j)  # velocity still lost while ramping the deceleration back to 0
            a = max(a - j * dt, -amax) if vel > need else min(a + j * dt, 0.0)
            vel += a * dt
            dist += max(vel, 0.0) * dt
        assert dist == pytest.approx(float(braking_distance(v0, amax, j)), rel=2e-3)
