"""Bearer-token auth for every call that moves the robot, changes state or streams views.

The token comes from the config (``api.token``), else the ``VITAC_API_TOKEN`` environment
variable, else ``api.token_file``; it is compared in constant time
(:func:`secrets.compare_digest`). No token configured = open API, which is allowed only on
a loopback bind (see :func:`vitac.server.daemon.check_bind`).

The token travels in the ``Authorization: Bearer`` header. Only the GET streams a browser
opens without headers (``<img src>`` for ``/v1/stream/*.mjpg``, ``EventSource`` for
``/v1/events``) may give it as ``?token=``; anywhere else a URL token is refused with a 401
saying so (URLs end up in logs, proxies and browser history).
"""
from __future__ import annotations

import os
import secrets
from pathlib import Path

from fastapi import HTTPException, Request, status

from vitac.runtime.errors import ConfigError
from vitac.server.config import ApiConfig

TOKEN_ENV = "VITAC_API_TOKEN"


def resolve_token(api: ApiConfig, environ: dict[str, str] | None = None) -> tuple[str | None, str]:
    """The configured token and where it came from (``config``, ``env``, ``file``, ``none``).

    Raises:
        ConfigError: ``token_file`` is set but unreadable or empty, or a token is shorter than 16.
    """
    env = os.environ if environ is None else environ
    if api.token:
        return api.token, "config"
    if env.get(TOKEN_ENV):
        token = env[TOKEN_ENV].strip()
        if len(token) < 16:
            raise ConfigError(TOKEN_ENV, "<hidden>", "token must be at least 16 characters")
        return token, "env"
    if api.token_file is not None:
        path = Path(api.token_file)
        try:
            token = path.read_text().splitlines()[0].strip() if path.read_text().strip() else ""
        except OSError as exc:
            raise ConfigError("api.token_file", str(path), f"cannot read token file: {exc}") from None
        if len(token) < 16:
            raise ConfigError("api.token_file", str(path), "token file is empty or shorter than 16 characters")
        return token, "file"
    return None, "none"


#: where a token in the URL (``?token=``) is accepted: GET streams a browser opens with
#: ``<img src>`` or ``EventSource``, which cannot set headers. Everywhere else it is refused
#: (a URL ends up in logs, proxies and browser history), mutating calls above all.
QUERY_TOKEN_HINT = ("send the token in the Authorization header (Bearer); ?token= is accepted only on "
                    "GET /v1/stream/*.mjpg and GET /v1/events")


class TokenGuard:
    """Checks the bearer token: 401 without credentials, 403 with a wrong token.

    Used as a FastAPI dependency (header only) and by :mod:`vitac.server.body_limit`
    before a body is read; :meth:`check` is the shared test.
    """

    def __init__(self, token: str | None):
        self._token = token.encode() if token else None

    @property
    def enabled(self) -> bool:
        return self._token is not None

    def check(self, authorization: str | None, query_token: str | None = None,
              allow_query: bool = False) -> tuple[int, str] | None:
        """None when allowed, else (HTTP status, reason).

        Args:
            authorization: the ``Authorization`` header, if any.
            query_token: the ``token`` query parameter, if any.
            allow_query: whether ``query_token`` counts (GET streams only).
        """
        if self._token is None:
            return None
        scheme, _, value = (authorization or "").partition(" ")
        if not value and query_token is not None:
            if not allow_query:
                return status.HTTP_401_UNAUTHORIZED, f"token in the URL refused: {QUERY_TOKEN_HINT}"
            scheme, value = "bearer", query_token
        if scheme.lower() != "bearer" or not value.strip():
            return status.HTTP_401_UNAUTHORIZED, "missing bearer token"
        if not secrets.compare_digest(value.strip().encode(), self._token):
            return status.HTTP_403_FORBIDDEN, "invalid token"
        return None

    def authorised(self, request: Request, allow_query: bool = False) -> bool:
        """Whether ``request`` carries the token (True with no token configured)."""
        return self.check(request.headers.get("authorization"), request.query_params.get("token"),
                          allow_query) is None

    def __call__(self, request: Request, allow_query: bool = False) -> None:
        problem = self.check(request.headers.get("authorization"), request.query_params.get("token"),
                             allow_query and request.method == "GET")
        if problem is not None:
            code, reason = problem
            headers = {"WWW-Authenticate": "Bearer"} if code == status.HTTP_401_UNAUTHORIZED else None
            raise HTTPException(code, reason, headers=headers)
