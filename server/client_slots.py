"""Caps on long-lived stream clients (SSE, MJPEG): per client address and in total.

A slot is taken when a stream opens and given back when it ends, however it ends
(:class:`SlotStreamingResponse` releases it after the response, the stream's own
``finally`` too; release is idempotent). Over the total: 503; over the per-address cap: 429;
both with ``Retry-After``. ``reserved`` slots of the total are kept for clients that carry
the token, so anonymous observers cannot take them all.
"""
from __future__ import annotations

import threading
from typing import Any, Callable

from fastapi import HTTPException
from fastapi.responses import StreamingResponse

RETRY_AFTER_S = 5


class Slot:
    """One open stream's place; :meth:`release` is idempotent."""

    def __init__(self, owner: "ClientSlots", peer: str):
        self._owner, self.peer = owner, peer
        self._released = False

    def release(self) -> None:
        if not self._released:
            self._released = True
            self._owner._release(self.peer)


class ClientSlots:
    """Counts open streams of one kind.

    Args:
        kind: what is counted, for the error text (``event streams``).
        total: open streams at most.
        per_peer: open streams per client address at most.
        reserved: slots of ``total`` that only trusted (token-carrying) clients may take.
    """

    def __init__(self, kind: str, total: int, per_peer: int, reserved: int = 0):
        self.kind, self.total, self.per_peer, self.reserved = kind, total, per_peer, reserved
        self._by_peer: dict[str, int] = {}
        self._open = 0
        self._lock = threading.Lock()

    @property
    def open(self) -> int:
        """Streams open now."""
        return self._open

    def acquire(self, peer: str, trusted: bool = False) -> Slot:
        """A slot for a stream from ``peer``.

        Raises:
            HTTPException: 503 when the total (for an anonymous client: less the reserve) is
                reached, 429 when ``peer`` has ``per_peer`` streams open.
        """
        limit = self.total if trusted else self.total - self.reserved
        with self._lock:
            if self._open >= limit:
                raise HTTPException(503, f"too many {self.kind}: {self._open} open, the limit is {limit}"
                                    + ("" if trusted else f" for clients without the token ({self.reserved} "
                                                           "kept for clients with it)"),
                                    headers={"Retry-After": str(RETRY_AFTER_S)})
            mine = self._by_peer.get(peer, 0)
            if mine >= self.per_peer:
                raise HTTPException(429, f"too many {self.kind} from {peer}: {mine} open, the limit per "
                                    f"client is {self.per_peer}", headers={"Retry-After": str(RETRY_AFTER_S)})
            self._by_peer[peer] = mine + 1
            self._open += 1
        return Slot(self, peer)

    def _release(self, peer: str) -> None:
        with self._lock:
            self._open -= 1
            left = self._by_peer.get(peer, 1) - 1
            if left > 0:
                self._by_peer[peer] = left
            else:
                self._by_peer.pop(peer, None)


def peer_of(scope: dict[str, Any]) -> str:
    """The client address of a request scope (``unknown`` without one)."""
    client = scope.get("client")
    return str(client[0]) if client else "unknown"


def once(*actions: Callable[[], None]) -> Callable[[], None]:
    """A function that runs ``actions`` in order the first time it is called, then nothing."""
    done = False

    def run() -> None:
        nonlocal done
        if not done:
            done = True
            for action in actions:
                action()

    return run


class SlotStreamingResponse(StreamingResponse):
    """A StreamingResponse that runs ``cleanup`` (give the slot back, leave the hub) when it
    ends, however it ends: also when the client left before the stream's first chunk, when
    the stream's own ``finally`` never runs. ``cleanup`` must be idempotent (:func:`once`)."""

    def __init__(self, content: Any, cleanup: Callable[[], None], status_code: int = 200, **kwargs: Any):
        super().__init__(content, status_code=status_code, **kwargs)
        self.cleanup = cleanup

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self.cleanup()
