"""The servo process: streams at its period in a child, applies messages in order, stops, pauses, dies loudly."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from vitac.runtime.control.servo_process import ServoProcess
from vitac.runtime.errors import ControllerError, InputError

N = 14


@pytest.fixture
def servo():
    sp = ServoProcess(0.004, np.full(N, 1.0), 8.0, 80.0, np.full(N, -0.25), np.full(N, 0.25), priority=None)
    yield sp
    sp.close()


def _collect(sp: ServoProcess, seconds: float) -> list:
    rows, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.01)
        rows += sp.read_new()
    return rows


def test_streams_to_a_target_at_its_period_and_stops_at_rest(servo):
    """Rows come every ~4 ms, reach the (clipped) target, and after stop() the stream is at rest."""
    servo.reset(np.zeros(N))
    servo.resume()
    used = servo.set_target(np.r_[np.full(N - 1, 0.1), 5.0], arrival_s=0.2)
    assert used[-1] == 0.25  # clipped to the upper limit, as the child will use it
    rows = _collect(servo, 1.0)
    assert len(rows) > 100
    t = np.array([r.time_s for r in rows])
    assert np.all(np.diff(t) > 0) and 3.0 < np.median(np.diff(t)) * 1e3 < 5.0
    assert rows[-1].serial == servo.serial
    np.testing.assert_allclose(rows[-1].position[:3], 0.1, atol=1e-6)
    servo.stop()
    _collect(servo, 0.3)
    assert servo.stopping and servo.at_rest


def test_messages_apply_in_order_and_pause_stops_rows(servo):
    """A reset right before a target is not lost (a pipe, not a mailbox); paused, no rows come."""
    servo.reset(np.full(N, 0.2))
    servo.set_target(np.full(N, 0.2), arrival_s=0.01)
    servo.resume()
    rows = _collect(servo, 0.2)
    np.testing.assert_allclose(rows[0].position, 0.2, atol=1e-6)
    servo.pause()
    time.sleep(0.05)
    servo.read_new()
    assert _collect(servo, 0.1) == []


def test_bad_vectors_are_refused_in_the_parent(servo):
    with pytest.raises(InputError, match="position"):
        servo.set_target(np.full(N - 1, 0.0))
    with pytest.raises(InputError, match="position"):
        servo.reset(np.full(N, np.nan))


def test_a_dead_child_is_reported(servo):
    os.kill(servo.info["pid"], signal.SIGKILL)
    deadline = time.monotonic() + 5.0
    while servo.alive and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not servo.alive
    with pytest.raises(ControllerError, match="servo process is gone"):
        servo.stop()


def test_an_error_in_the_child_reaches_the_parent_with_its_message(servo):
    """A Ruckig error ends the child; failure() and the parent's ControllerError carry Ruckig's message."""
    servo.reset(np.zeros(N), np.full(N, 1e8))  # finite, so the parent passes it; Ruckig cannot brake it
    servo.set_target(np.full(N, 0.1), arrival_s=0.1)
    servo.resume()
    deadline = time.monotonic() + 5.0
    while servo.alive and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not servo.alive
    with pytest.raises(ControllerError, match="servo process is gone.*Ruckig"):
        servo.stop()
    assert "servo loop:" in servo.failure() and "Ruckig" in servo.failure()
