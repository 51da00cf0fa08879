"""Shared FastAPI dependencies: the controller handle and the token guard."""
from __future__ import annotations

from typing import Any

from fastapi import Request


def get_controller(request: Request) -> Any:
    """The process's one :class:`~vitac.runtime.control.TracingController`."""
    return request.app.state.controller


def require_token(request: Request) -> None:
    """401/403 unless the ``Authorization`` header carries the bearer token (no-op without one).

    A token in the URL is refused here (see :data:`vitac.server.auth.QUERY_TOKEN_HINT`).
    """
    request.app.state.guard(request)


def require_stream_token(request: Request) -> None:
    """As :func:`require_token`, but a GET may give the token as ``?token=`` (``<img src>``)."""
    request.app.state.guard(request, allow_query=True)
