"""Thread-safe fan-out of controller events to any number of subscribers.

Each subscriber has its own bounded queue; a slow subscriber loses its oldest events (and
is told how many through ``dropped``) instead of blocking the control loop.
"""
from __future__ import annotations

import collections
import threading
import time
from typing import Any

from vitac.runtime.control.states import ControllerEvent

__all__ = ["EventBus", "EventSubscription"]


class EventSubscription:
    """One subscriber's queue of :class:`ControllerEvent`.

    Attributes:
        dropped: events lost because the queue was full.
    """

    def __init__(self, bus: "EventBus", maxlen: int):
        self._bus = bus
        self._queue: collections.deque[ControllerEvent] = collections.deque()
        self._maxlen = maxlen
        self._cond = threading.Condition()
        self._closed = False
        self.dropped = 0

    def _put(self, event: ControllerEvent) -> None:
        with self._cond:
            if self._closed:
                return
            if len(self._queue) >= self._maxlen:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(event)
            self._cond.notify_all()

    def get(self, timeout: float | None = None) -> ControllerEvent | None:
        """The next event, waiting up to ``timeout`` [s] (None = forever); None on timeout or close."""
        with self._cond:
            if not self._queue and not self._closed:
                self._cond.wait_for(lambda: self._queue or self._closed, timeout)
            return self._queue.popleft() if self._queue else None

    def drain(self) -> list[ControllerEvent]:
        """Every queued event, without waiting."""
        with self._cond:
            out = list(self._queue)
            self._queue.clear()
            return out

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop receiving events and wake a waiting ``get``; idempotent."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._bus._remove(self)

    def __enter__(self) -> "EventSubscription":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EventBus:
    """Publishes events to every open subscription."""

    def __init__(self, maxlen: int = 1000):
        self._subs: list[EventSubscription] = []
        self._lock = threading.Lock()
        self._maxlen = maxlen

    def subscribe(self) -> EventSubscription:
        sub = EventSubscription(self, self._maxlen)
        with self._lock:
            self._subs.append(sub)
        return sub

    def publish(self, kind: str, **data: Any) -> ControllerEvent:
        """Send ``ControllerEvent(time.time(), kind, data)`` to every subscriber."""
        event = ControllerEvent(time.time(), kind, data)
        with self._lock:
            subs = list(self._subs)
        for sub in subs:
            sub._put(event)
        return event

    def _remove(self, sub: EventSubscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def close(self) -> None:
        """Close every subscription."""
        with self._lock:
            subs = list(self._subs)
        for sub in subs:
            sub.close()
