"""Bearer-token auth for every call that moves the robot, changes state or streams views.

The token comes from the config (``api.token``), else the ``VITAC_API_TOKEN`` environment
variable, else ``api.token_file``; it is compared in constant time
(:func:`secrets.compare_digest`). No token configured = open API, which is allowed only on
a loopback bind (see :func:`vitac.server.daemon.check_bind`).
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


class TokenGuard:
    """A FastAPI dependency: 401 without credentials, 403 with a wrong token."""

    def __init__(self, token: str | None):
        self._token = token.encode() if token else None

    @property
    def enabled(self) -> bool:
        return self._token is not None

    def __call__(self, request: Request) -> None:
        if self._token is None:
            return
        header = request.headers.get("authorization", "")
        scheme, _, value = header.partition(" ")
        if not value and "token" in request.query_params:  # <img src> cannot send headers
            scheme, value = "bearer", request.query_params["token"]
        if scheme.lower() != "bearer" or not value:
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing bearer token",
                                headers={"WWW-Authenticate": "Bearer"})
        if not secrets.compare_digest(value.strip().encode(), self._token):
            raise HTTPException(status.HTTP_403_FORBIDDEN, "invalid token")
