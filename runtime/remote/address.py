"""Telling a policy server's address from a model file: ``ws://host:port[?image_codec=jpeg&...]``.

``load_policy``, ``vitac trace --model``, ``vitac eval --model`` and the daemon's ``model:``
take either an ``.onnx`` path or a server address. Settings that a command line cannot pass
otherwise ride in the query string (:data:`QUERY_KEYS`: the image codec, its quality, the
timeouts); the token never does (it would end up in logs and shell history): it comes from
``remote.token_file`` or the environment (:mod:`~vitac.runtime.remote.auth`).

A ``pathlib.Path`` collapses ``ws://host`` to ``ws:/host``; that form is accepted too, since
the CLIs and config models pass ``--model`` through ``Path``.
"""
from __future__ import annotations

import re
import urllib.parse
from pathlib import Path
from typing import Any

from vitac.runtime.errors import ConfigError

__all__ = ["is_remote_model", "parse_remote_model", "QUERY_KEYS"]

_SCHEME = re.compile(r"^(wss?):/+(.*)$", re.IGNORECASE)
#: Query-string keys and their types (fields of :class:`~vitac.runtime.remote.remote_policy.RemotePolicyConfig`).
QUERY_KEYS: dict[str, type] = {"image_codec": str, "jpeg_quality": int, "connect_timeout_s": float,
                               "request_timeout_s": float}


def is_remote_model(model: str | Path | None) -> bool:
    """Whether ``model`` names a policy server (``ws://`` or ``wss://``) rather than a file."""
    return model is not None and not hasattr(model, "predict") and _SCHEME.match(str(model)) is not None


def parse_remote_model(model: str | Path) -> tuple[str, dict[str, Any]]:
    """``(url, settings)`` of a server address: the URL without its query, the query's settings.

    Raises:
        ConfigError: not a ``ws://host:port`` address, a port missing, or an unknown query key.
    """
    m = _SCHEME.match(str(model))
    if m is None:
        raise ConfigError("model", str(model), "a policy server address ws://host:port")
    scheme, rest = m.group(1).lower(), m.group(2)
    parts = urllib.parse.urlsplit(f"{scheme}://{rest}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None:
        raise ConfigError("model", str(model), "a policy server address with a host and a port (ws://host:8765)")
    settings: dict[str, Any] = {}
    for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        if key not in QUERY_KEYS:
            raise ConfigError(f"model?{key}", values[-1], f"one of {sorted(QUERY_KEYS)} (the token goes in "
                                                           f"remote.token_file or VITAC_POLICY_TOKEN, never the URL)")
        try:
            settings[key] = QUERY_KEYS[key](values[-1])
        except ValueError:
            raise ConfigError(f"model?{key}", values[-1], f"a {QUERY_KEYS[key].__name__}") from None
    url = urllib.parse.urlunsplit((scheme, parts.netloc, parts.path, "", ""))
    return url, settings
