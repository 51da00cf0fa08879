"""The controller's events for every SSE client at once, without a thread per client.

Each SSE client used to wait on its own subscription in the event loop's shared thread
pool (``asyncio.to_thread(subscription.get, 0.5)``): eight clients filled the pool and
starved everything else that used it (the camera views). :class:`EventHub` holds one
subscription, drains it on the event loop every ``poll_s`` [s] (``drain`` never blocks)
while any client listens, and copies each event into every client's bounded queue; a slow
client loses its oldest events (counted in ``dropped``), never blocks the others.
"""
from __future__ import annotations

import asyncio
import collections
from typing import Any


class EventClient:
    """One SSE client's queue (filled by :class:`EventHub`)."""

    def __init__(self, maxlen: int):
        self._queue: collections.deque = collections.deque(maxlen=maxlen)
        self._ready = asyncio.Event()
        self.dropped = 0

    def _put(self, event: Any) -> None:
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append(event)
        self._ready.set()

    async def get(self, timeout_s: float) -> Any | None:
        """The next event, or None after ``timeout_s`` [s]."""
        if not self._queue:
            self._ready.clear()
            try:
                await asyncio.wait_for(self._ready.wait(), timeout_s)
            except asyncio.TimeoutError:
                return None
        return self._queue.popleft() if self._queue else None


class EventHub:
    """Fan-out of one controller subscription to any number of SSE clients.

    Args:
        controller: has ``subscribe() -> subscription`` with ``drain()`` and ``close()``.
        poll_s: how often the subscription is drained [s] (the added latency at most).
        maxlen: events queued per client at most.
    """

    def __init__(self, controller: Any, poll_s: float = 0.05, maxlen: int = 1000):
        self._controller, self.poll_s, self.maxlen = controller, poll_s, maxlen
        self._clients: set[EventClient] = set()
        self._task: asyncio.Task | None = None

    def join(self) -> EventClient:
        """A new client (call on the event loop); the hub subscribes on the first."""
        client = EventClient(self.maxlen)
        self._clients.add(client)
        if self._task is None or self._task.done():
            subscription = self._controller.subscribe()
            self._task = asyncio.get_running_loop().create_task(self._pump(subscription), name="vitac-events")
        return client

    def leave(self, client: EventClient) -> None:
        """``client`` is gone; the hub unsubscribes after the last."""
        self._clients.discard(client)

    async def _pump(self, subscription: Any) -> None:
        try:
            while self._clients:
                for event in subscription.drain():
                    for client in list(self._clients):
                        client._put(event)
                await asyncio.sleep(self.poll_s)
        finally:
            subscription.close()
