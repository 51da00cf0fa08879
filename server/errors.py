"""Map the project's errors to HTTP responses: a status, a reason, never a traceback."""
from __future__ import annotations

import logging
import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from vitac.runtime.errors import (ConfigError, ControllerError, EpisodeError, EpisodeStorageError, InputError,
                                  ModelError, VitacError)

log = logging.getLogger(__name__)

#: error class -> HTTP status; the first match in this order wins.
STATUS_BY_ERROR: tuple[tuple[type[VitacError], int], ...] = (
    (ControllerError, 409),
    (InputError, 422),
    (ConfigError, 422),
    (EpisodeStorageError, 507),  # the episodes directory is read-only, missing or full: not a 404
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


#: characters of an offending input echoed back in a 422 at most.
ECHO_CHARS = 80


def safe_text(text: str, limit: int | None = None) -> str:
    """``text`` writable as UTF-8 JSON: lone surrogates escaped (``\\ud800``), cut at ``limit``."""
    if limit is not None and len(text) > limit:
        text = text[:limit] + f"... ({len(text)} characters)"
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def echo(value: Any) -> Any:
    """What a 422 shows of an offending input: finite numbers, booleans and None as they are,
    NaN/Infinity as the words, text (and anything else, as its repr) cut to :data:`ECHO_CHARS`;
    a large body is never echoed back whole."""
    if value is None or isinstance(value, (bool, int)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else ("NaN" if math.isnan(value) else
                                                    ("Infinity" if value > 0 else "-Infinity"))
    if isinstance(value, str):
        return safe_text(value, ECHO_CHARS)
    return safe_text(repr(value), ECHO_CHARS)


def validation_body(exc: RequestValidationError) -> dict:
    """The 422 body: per problem its location, message, type and a short, serialisable echo."""
    detail = []
    for err in exc.errors():
        item = {"loc": [p if isinstance(p, int) else safe_text(str(p), ECHO_CHARS) for p in err.get("loc", ())],
                "msg": safe_text(str(err.get("msg", "")), 300), "type": str(err.get("type", ""))}
        if "input" in err:
            item["input"] = echo(err["input"])
        detail.append(item)
    return {"detail": detail}


def install_error_handlers(app: FastAPI) -> None:
    """Register the VitacError -> HTTP mapping, a serialisable 422 and a no-traceback 500 handler."""

    @app.exception_handler(RequestValidationError)
    async def _invalid_request(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(validation_body(exc), status_code=422)

    @app.exception_handler(VitacError)
    async def _vitac_error(_: Request, exc: VitacError) -> JSONResponse:
        code = next(c for cls, c in STATUS_BY_ERROR if isinstance(exc, cls))
        return JSONResponse(error_body(exc), status_code=code)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"error": "InternalError", "detail": "internal error; see the daemon log"},
                            status_code=500)
