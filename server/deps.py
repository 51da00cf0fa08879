"""Shared FastAPI dependencies: the controller handle and the token guard."""
from __future__ import annotations

from typing import Any

from fastapi import Request


def get_controller(request: Request) -> Any:
    """The process's one :class:`~vitac.runtime.control.TracingController`."""
    return request.app.state.controller


def require_token(request: Request) -> None:
    """401/403 unless the request carries the configured bearer token (no-op without one)."""
    request.app.state.guard(request)
