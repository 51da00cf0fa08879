"""Pacer: absolute deadlines, no drift, re-anchoring instead of catch-up bursts."""
import pytest

from vitac.runtime.errors import ConfigError
from vitac.runtime.pacer import Pacer


class FakeClock:
    """A clock that only moves when slept on or when the 'work' advances it."""

    def __init__(self):
        self.t = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt


def test_work_time_does_not_accumulate_into_drift():
    """With 1 ms of work per 4 ms period the loop sleeps 3 ms and the k-th wake-up is at t0 + k*period."""
    clock = FakeClock()
    pacer = Pacer(0.004, clock=clock, sleep=clock.sleep)
    t0 = pacer.start()
    for k in range(1, 101):
        clock.t += 0.001  # the work
        lateness = pacer.wait()
        assert lateness < 0
        assert clock.t == pytest.approx(t0 + k * 0.004, abs=1e-9)
    assert pacer.reanchors == 0
    assert all(s == pytest.approx(0.003, abs=1e-9) for s in clock.sleeps)


def test_late_by_less_than_a_period_catches_up_without_reanchoring():
    """A 6 ms iteration (1.5 periods) is followed by a short sleep; the deadline grid is kept."""
    clock = FakeClock()
    pacer = Pacer(0.004, clock=clock, sleep=clock.sleep)
    t0 = pacer.start()
    clock.t += 0.006
    assert pacer.wait() == pytest.approx(0.002)  # 2 ms late at the first deadline: no sleep
    clock.t += 0.001
    pacer.wait()
    assert clock.t == pytest.approx(t0 + 0.008)
    assert pacer.reanchors == 0


def test_falling_behind_by_more_than_a_period_reanchors():
    """A 20 ms stall re-anchors at now: the next wake-up is one period later, not a burst of five."""
    clock = FakeClock()
    pacer = Pacer(0.004, clock=clock, sleep=clock.sleep)
    pacer.start()
    clock.t += 0.020
    pacer.wait()
    assert pacer.reanchors == 1
    stalled_at = clock.t
    pacer.wait()
    assert clock.t == pytest.approx(stalled_at + 0.004)


def test_zero_lag_reanchors_on_any_lateness():
    """max_lag_s=0 (a simulated controller): any late iteration re-anchors."""
    clock = FakeClock()
    pacer = Pacer(0.004, max_lag_s=0.0, clock=clock, sleep=clock.sleep)
    pacer.start()
    clock.t += 0.0041
    pacer.wait()
    assert pacer.reanchors == 1


def test_a_non_positive_period_is_refused_naming_it():
    """period_s <= 0 raises ConfigError naming the field."""
    with pytest.raises(ConfigError, match="period_s"):
        Pacer(0.0)
