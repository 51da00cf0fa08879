"""Refuse a request body before reading it: the token first, then its size, then its pace.

FastAPI reads and parses a body before a route's dependencies run, so the token check of
a route comes after the whole body is in memory. :class:`BodyGuardMiddleware` (pure ASGI,
outermost) decides from the head alone:

1. a mutating method (POST, PUT, PATCH, DELETE) without the bearer token: 401/403, the body
   unread (every mutating call of this API needs the token, so this only moves the check
   before the read; it also guards a route that forgot its dependency);
2. a ``Content-Length`` over ``max_body_bytes``: 413, the body unread;
3. otherwise the body is read here, at most ``max_body_bytes`` (a chunked body that grows
   past it: 413) within ``body_timeout_s`` (slower: 408), and replayed to the app.

Every early answer closes the connection (``Connection: close``) so an unread body is not
parsed as the next request.
"""
from __future__ import annotations

import asyncio
import json
from typing import Any, Awaitable, Callable

from starlette.datastructures import Headers, QueryParams

from vitac.server.auth import TokenGuard

Scope = dict[str, Any]
Message = dict[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class _TooLarge(Exception):
    pass


async def send_json_error(send: Send, status: int, detail: str, extra_headers: dict[str, str] | None = None) -> None:
    """A small JSON error response (``{"detail": ...}``) that closes the connection."""
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               (b"connection", b"close")]
    headers += [(k.lower().encode(), v.encode()) for k, v in (extra_headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body, "more_body": False})


class BodyGuardMiddleware:
    """ASGI middleware: token and size of a request body checked before it is read.

    Args:
        app: the wrapped ASGI app.
        guard: the token guard (no check when it has no token).
        max_body_bytes: body size at most [bytes].
        body_timeout_s: time to receive the whole body at most [s].
    """

    def __init__(self, app: Callable, guard: TokenGuard, max_body_bytes: int, body_timeout_s: float):
        self.app, self.guard = app, guard
        self.max_body_bytes, self.body_timeout_s = max_body_bytes, body_timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        method = scope["method"]
        if method in MUTATING:
            query = QueryParams(scope.get("query_string", b""))
            problem = self.guard.check(headers.get("authorization"), query.get("token"))
            if problem is not None:
                code, reason = problem
                await send_json_error(send, code, reason, {"WWW-Authenticate": "Bearer"} if code == 401 else None)
                return
        length_text = headers.get("content-length")
        chunked = "chunked" in headers.get("transfer-encoding", "").lower()
        if length_text is not None:
            try:
                length = int(length_text)
            except ValueError:
                await send_json_error(send, 400, f"Content-Length {length_text!r} is not a whole number")
                return
            if length > self.max_body_bytes:
                await send_json_error(send, 413, f"request body of {length} bytes exceeds the limit of "
                                                 f"{self.max_body_bytes} bytes")
                return
            if length == 0 and not chunked:
                await self.app(scope, receive, send)
                return
        elif not chunked:
            await self.app(scope, receive, send)
            return
        try:
            body = await asyncio.wait_for(self._read(receive), self.body_timeout_s)
        except _TooLarge:
            await send_json_error(send, 413, f"request body exceeds the limit of {self.max_body_bytes} bytes")
            return
        except asyncio.TimeoutError:
            await send_json_error(send, 408, f"request body not received within {self.body_timeout_s:g} s")
            return
        if body is None:  # the client went away
            return
        await self.app(scope, _replay(body, receive), send)

    async def _read(self, receive: Receive) -> bytes | None:
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return None
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                raise _TooLarge()
            chunks.append(chunk)
            if not message.get("more_body", False):
                return b"".join(chunks)


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that yields ``body`` once, then defers to the real one (disconnects)."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay
