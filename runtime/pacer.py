"""Pacer: one fixed-period loop on absolute deadlines, shared by every periodic loop of the runtime.

The servo thread, the synchronous loop, the servo process's child and the fake EGM
controller all wake up every ``period_s`` on deadlines ``t_k = t_0 + k * period_s`` of a
monotonic clock (``time.perf_counter`` = ``CLOCK_MONOTONIC`` on Linux, the same clock in
every process), never on ``sleep(period)`` after the work, so the work's own duration does
not accumulate into drift. A loop that has fallen further behind than ``max_lag_s``
re-anchors (``t_0 = now``) instead of firing a burst of catch-up iterations; the skipped
time shows as one long period in the deadline bookkeeping (``DeadlineMonitor``), where it is
counted as a miss.
"""
from __future__ import annotations

import time
from collections.abc import Callable

from vitac.runtime.errors import ConfigError

__all__ = ["Pacer"]


class Pacer:
    """Sleep to the next deadline of a fixed-period loop.

    Args:
        period_s: loop period in [s].
        max_lag_s: re-anchor once the loop is this far behind its deadline [s]; None = one
            period (the servo loops). 0 re-anchors on any lateness (a simulated controller
            that must never send a burst of catch-up messages).
        clock: monotonic clock in [s] (``time.perf_counter``; ``time.monotonic`` for a loop
            that stamps its messages with it).
        sleep: how to wait [s] (injectable for tests).

    Example::

        pacer = Pacer(0.004)
        pacer.start()
        while running:
            work()
            pacer.wait()
    """

    def __init__(self, period_s: float, max_lag_s: float | None = None,
                 clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep):
        if not period_s > 0:
            raise ConfigError("period_s", period_s, "a positive period [s]")
        self.period_s = float(period_s)
        self.max_lag_s = self.period_s if max_lag_s is None else float(max_lag_s)
        self.clock, self._sleep = clock, sleep
        self.next_deadline = clock()
        self.reanchors = 0

    def start(self) -> float:
        """Anchor the deadlines at now; returns now [s]."""
        self.next_deadline = self.clock()
        return self.next_deadline

    def wait(self) -> float:
        """Sleep until the next deadline (or re-anchor when behind by more than ``max_lag_s``).

        Returns:
            how late the loop was at the deadline it just passed [s] (<= 0: on time).
        """
        self.next_deadline += self.period_s
        delay = self.next_deadline - self.clock()
        if delay > 0:
            self._sleep(delay)
        elif -delay > self.max_lag_s or (self.max_lag_s == 0.0 and delay <= 0):
            self.next_deadline = self.clock()
            self.reanchors += 1
        return -delay
