"""Map the project's errors to HTTP responses: a status, a reason, never a traceback."""
from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from vitac.runtime.errors import (ConfigError, ControllerError, EpisodeError, InputError, ModelError,
                                  VitacError)

log = logging.getLogger(__name__)

#: error class -> HTTP status; the first match in this order wins.
STATUS_BY_ERROR: tuple[tuple[type[VitacError], int], ...] = (
    (ControllerError, 409),
    (InputError, 422),
    (ConfigError, 422),
    (EpisodeError, 404),
    (ModelError, 503),
    (VitacError, 400),
)


def error_body(exc: VitacError) -> dict:
    """JSON body of an error: its class, message and any explanatory attributes."""
    body = {"error": type(exc).__name__, "detail": str(exc)}
    for attr in ("reason", "state", "field"):
        value = getattr(exc, attr, None)
        if value is not None:
            body[attr] = getattr(value, "value", value)
    return body


def install_error_handlers(app: FastAPI) -> None:
    """Register the VitacError -> HTTP mapping and a no-traceback 500 handler."""

    @app.exception_handler(VitacError)
    async def _vitac_error(_: Request, exc: VitacError) -> JSONResponse:
        code = next(c for cls, c in STATUS_BY_ERROR if isinstance(exc, cls))
        return JSONResponse(error_body(exc), status_code=code)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"error": "InternalError", "detail": "internal error; see the daemon log"},
                            status_code=500)
