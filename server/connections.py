"""Bounded TCP connections for the daemon: a cap on their number and a request-head timeout.

uvicorn (h11) times a connection out only after a response (``timeout_keep_alive``): a
peer that connects and sends nothing, or dribbles a request head byte by byte, holds a
file descriptor for ever, and about a thousand of them exhaust the process's descriptors.
:class:`GuardedH11Protocol` adds two bounds, set from :class:`ConnectionLimits`:

- a *head timeout*: from its opening, and again after each response, a connection must
  deliver a complete request head within ``header_timeout_s`` [s], or it is closed
  (data arriving does not reset it, so a byte-by-byte head does not help);
- a *connection cap*: when a new connection would exceed ``max_connections``, the one
  that has been idle longest (no request in progress) is closed; only when every other
  connection is busy is the new one refused. A client that sends its request as it
  connects is therefore never crowded out by idle peers.

Descriptors stay within ``max_connections``, the accept bursts of a flood (asyncio accepts
up to the listen backlog at a time, before the cap can close any) and the process's own
files: :func:`descriptors_needed`, which :func:`ensure_descriptor_budget` fits into
``RLIMIT_NOFILE`` at start-up.
"""
from __future__ import annotations

import asyncio
import logging
import resource
from dataclasses import dataclass, field
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from vitac.runtime.errors import ConfigError

log = logging.getLogger(__name__)

#: descriptors kept for everything but client connections (episode files, models, threads, pipes).
RESERVED_DESCRIPTORS = 256
#: listen backlog, which is also how many connections asyncio accepts per readiness of the
#: listening socket: a flood can open this many descriptors before the cap closes any.
ACCEPT_BACKLOG = 256
#: accept rounds whose descriptors may be open before their evictions have closed them.
ACCEPT_ROUNDS_IN_FLIGHT = 4


def descriptors_needed(max_connections: int) -> int:
    """File descriptors the daemon may hold at most: the cap, the accept rounds in flight
    past it (a flood), and the reserve."""
    return max_connections + ACCEPT_BACKLOG * ACCEPT_ROUNDS_IN_FLIGHT + RESERVED_DESCRIPTORS


@dataclass
class ConnectionLimits:
    """The bounds one server applies, and its shared table of idle connections.

    Attributes:
        max_connections: open connections at most.
        header_timeout_s: time for a complete request head [s].
        evicted: connections closed to make room for a new one (a count).
        timed_out: connections closed by the head timeout (a count).
        refused: new connections closed because every other one was busy (a count).
    """

    max_connections: int
    header_timeout_s: float
    evicted: int = 0
    timed_out: int = 0
    refused: int = 0
    #: idle connections, oldest first (dicts keep insertion order): eviction is O(1).
    idle: dict["GuardedH11Protocol", None] = field(default_factory=dict, repr=False)


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a request-head timeout and a connection cap.

    A subclass bound to one :class:`ConnectionLimits` is made by :func:`guarded_protocol`.
    """

    limits: ConnectionLimits

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._head_timer: asyncio.TimerHandle | None = None

    # --- idle bookkeeping ---------------------------------------------------------------
    def _mark_idle(self) -> None:
        """No request in progress: join the idle table and start the head timer."""
        self.limits.idle.pop(self, None)
        self.limits.idle[self] = None
        self._cancel_head_timer()
        self._head_timer = self.loop.call_later(self.limits.header_timeout_s, self._head_timeout)

    def _mark_busy(self) -> None:
        self.limits.idle.pop(self, None)
        self._cancel_head_timer()

    def _cancel_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _in_request(self) -> bool:
        """Whether a request head has arrived and its response is not complete."""
        if self.conn.their_state is not h11.IDLE:
            return True
        return self.cycle is not None and not self.cycle.response_complete

    def _head_timeout(self) -> None:
        self._head_timer = None
        if not self._in_request() and not self.transport.is_closing():
            self.limits.timed_out += 1
            self._drop()

    def _drop(self) -> None:
        self.limits.idle.pop(self, None)
        self._cancel_head_timer()
        self.transport.close()

    # --- asyncio.Protocol ---------------------------------------------------------------
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._mark_idle()
        if len(self.connections) <= self.limits.max_connections:
            return
        victim = next((c for c in self.limits.idle if c is not self), None)
        if victim is not None:
            self.limits.evicted += 1
            victim._drop()
        else:
            self.limits.refused += 1
            self._drop()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self._in_request() and self in self.limits.idle:
            self._mark_busy()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if self.transport.is_closing():
            return
        if self._in_request():  # a pipelined request was already parsed
            self._mark_busy()
        else:
            self._mark_idle()

    def connection_lost(self, exc: Exception | None) -> None:
        self.limits.idle.pop(self, None)
        self._cancel_head_timer()
        super().connection_lost(exc)


def guarded_protocol(limits: ConnectionLimits) -> type[GuardedH11Protocol]:
    """A :class:`GuardedH11Protocol` subclass bound to ``limits`` (uvicorn's ``http=``)."""
    return type("GuardedH11Protocol", (GuardedH11Protocol,), {"limits": limits})


def uvicorn_options(api: Any, limits: ConnectionLimits) -> dict[str, Any]:
    """The connection-bounding keyword arguments of ``uvicorn.Config`` for ``api`` (an ApiConfig).

    ``limit_concurrency`` (503 past it) is only a backstop above the cap, within the
    descriptor reserve: uvicorn counts idle connections in it, so at the cap itself it would
    answer 503 to a client crowded by idle peers, and for an instant after an eviction the
    closed connection is still counted.
    """
    return {"http": guarded_protocol(limits), "limit_concurrency": api.max_connections + RESERVED_DESCRIPTORS // 2,
            "timeout_keep_alive": api.keep_alive_s, "h11_max_incomplete_event_size": api.max_header_bytes,
            "backlog": ACCEPT_BACKLOG}


def ensure_descriptor_budget(max_connections: int) -> int:
    """Raise the soft ``RLIMIT_NOFILE`` to :func:`descriptors_needed` if it is lower; returns it.

    Raises:
        ConfigError: the hard limit is too low (naming ``api.max_connections``).
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = descriptors_needed(max_connections)
    if soft != resource.RLIM_INFINITY and soft < need:
        if hard != resource.RLIM_INFINITY and hard < need:
            spare = need - max_connections
            raise ConfigError("api.max_connections", max_connections,
                              f"needs {need} file descriptors ({spare} beyond the connections for files and "
                              f"accept bursts), but the hard RLIMIT_NOFILE is {hard} (raise LimitNOFILE in "
                              f"the unit or lower api.max_connections to at most {hard - spare})")
        resource.setrlimit(resource.RLIMIT_NOFILE, (need, hard))
        log.info("raised the soft RLIMIT_NOFILE from %d to %d for api.max_connections %d", soft, need,
                 max_connections)
        soft = need
    return soft
