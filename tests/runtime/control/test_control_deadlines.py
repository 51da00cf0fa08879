"""Servo timing faults at the defaults: a 4 ms loop may not stutter or stall for long on a robot."""
from __future__ import annotations

import pytest

from vitac.runtime.control import ControllerConfig
from vitac.runtime.control.safety import DeadlineMonitor
from vitac.runtime.control.states import ControllerFault, FaultKind

PERIOD = 0.004


def _ticks(monitor: DeadlineMonitor, periods: list[float]) -> None:
    t = 0.0
    monitor.tick(t, t)
    for p in periods:
        t += p
        monitor.tick(t, t)


def test_a_gap_of_six_periods_faults_at_the_defaults():
    """One 24 ms servo gap (9.6 mm of TCP travel at 0.4 m/s without a fresh reference) is a missed_deadline fault."""
    m = DeadlineMonitor(PERIOD, ControllerConfig())
    with pytest.raises(ControllerFault) as exc:
        _ticks(m, [PERIOD] * 50 + [0.024])
    assert exc.value.fault.kind == FaultKind.MISSED_DEADLINE and exc.value.fault.data["gap_s"] == pytest.approx(0.024)


def test_six_misses_in_a_second_fault_at_the_defaults():
    """Six 7 ms periods spread over one second (a stuttering loop) fault."""
    m = DeadlineMonitor(PERIOD, ControllerConfig())
    with pytest.raises(ControllerFault) as exc:
        _ticks(m, ([PERIOD] * 30 + [0.007]) * 6)
    assert exc.value.fault.data["misses"] == 6


def test_a_rare_hiccup_is_tolerated():
    """Five misses a second, each second, and a single 16 ms gap do not fault; they are counted."""
    m = DeadlineMonitor(PERIOD, ControllerConfig())
    _ticks(m, ([PERIOD] * 55 + [0.007]) * 15 + [PERIOD] * 250 + [0.016] + [PERIOD] * 10)
    assert m.missed == 16 and m.max_gap == pytest.approx(0.016)


def test_the_simulator_daemon_does_not_fault_on_timing():
    """`vitac serve --sim` without a config turns deadline faults off (the wall clock of a laptop is no RT system)."""
    import argparse

    from vitac.server.cli import config_from_args

    args = argparse.Namespace(config=None, sim=True, model=None, policy=None, episodes_dir=None, host=None,
                              port=None, object=None, json_logs=False)
    assert config_from_args(args).controller["deadline_fault"] is False
