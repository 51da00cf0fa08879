"""The policy server's shared-secret token: where it comes from and how it is compared.

The token is a shared secret (``openssl rand -hex 32``) read from a file (``--token-file``,
first line, surrounding whitespace stripped) or the environment variable :data:`TOKEN_ENV`.
The client sends it in the handshake (``Authorization: Bearer <token>``); the server compares
it in constant time (:func:`hmac.compare_digest`), so response timing tells nothing about
how much of a guess was right. The token is never logged. A token file readable by others
than its owner is accepted with a warning (what ssh would refuse outright is the operator's
call here: the lab may share the account).
"""
from __future__ import annotations

import hmac
import logging
import os
import stat
from pathlib import Path

from vitac.runtime.errors import ConfigError

__all__ = ["TOKEN_ENV", "TOKEN_FILE_ENV", "read_token", "resolve_token", "token_matches"]

#: Environment variable holding the token itself.
TOKEN_ENV = "VITAC_POLICY_TOKEN"
#: Environment variable naming a token file.
TOKEN_FILE_ENV = "VITAC_POLICY_TOKEN_FILE"
#: Shortest token accepted [characters].
MIN_TOKEN_CHARS = 16

_log = logging.getLogger(__name__)


def read_token(path: str | Path, field: str = "token_file") -> str:
    """The token in ``path`` (its first line, stripped).

    Raises:
        ConfigError: the file is missing, unreadable, empty or shorter than :data:`MIN_TOKEN_CHARS`.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        mode = path.stat().st_mode
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(field, str(path), f"cannot read the token file: {exc}") from None
    token = (text.splitlines() or [""])[0].strip()
    _check(token, field, str(path))
    if mode & (stat.S_IRGRP | stat.S_IROTH):
        _log.warning("token file %s is readable by group/others (chmod 600 it)", path)
    return token


def _check(token: str, field: str, where: str) -> None:
    if len(token) < MIN_TOKEN_CHARS:
        raise ConfigError(field, where, f"the token must be at least {MIN_TOKEN_CHARS} characters "
                                        f"(got {len(token)}; make one with `openssl rand -hex 32`)")


def resolve_token(token: str | None = None, token_file: str | Path | None = None) -> str | None:
    """The token to use: ``token``, else ``token_file``, else :data:`TOKEN_ENV`, else the file
    named by :data:`TOKEN_FILE_ENV`; None when none is set.

    Raises:
        ConfigError: a token shorter than :data:`MIN_TOKEN_CHARS`, or an unreadable file.
    """
    if token:
        _check(token, "token", "<argument>")
        return token
    if token_file:
        return read_token(token_file)
    env = os.environ.get(TOKEN_ENV)
    if env:
        _check(env.strip(), TOKEN_ENV, "<environment>")
        return env.strip()
    env_file = os.environ.get(TOKEN_FILE_ENV)
    if env_file:
        return read_token(env_file, TOKEN_FILE_ENV)
    return None


def token_matches(expected: str, header: str | None) -> bool:
    """Whether an ``Authorization`` header value carries ``expected`` (``Bearer <token>``), in constant time."""
    if not header:
        return False
    scheme, _, given = header.strip().partition(" ")
    if scheme.lower() != "bearer":
        return False
    return hmac.compare_digest(given.strip().encode("utf-8"), expected.encode("utf-8"))
