"""Security headers: a Content-Security-Policy on the dashboard, no-sniff and no-referrer on all.

The dashboard (``GET /``) is one HTML file with its script inline. Its policy allows only
that script, by its SHA-256 hash (computed from the file, so an edit of the dashboard needs
no edit here), scripts from this origin, and fetches, images and event streams from this
origin: an episode id or error text that reached the page as HTML could not run script.
Styles may be inline (the page's ``<style>`` and ``style=`` attributes; no script runs from CSS).
"""
from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path
from typing import Any, Awaitable, Callable

_SCRIPT = re.compile(r"<script(?P<attrs>[^>]*)>(?P<body>.*?)</script>", re.DOTALL | re.IGNORECASE)

#: headers on every response.
COMMON_HEADERS = {"x-content-type-options": "nosniff", "referrer-policy": "no-referrer"}


def inline_script_hashes(html: str) -> list[str]:
    """CSP source expressions (``'sha256-...'``) of every inline ``<script>`` of ``html``."""
    out = []
    for m in _SCRIPT.finditer(html):
        if "src=" in m.group("attrs").lower():
            continue
        digest = hashlib.sha256(m.group("body").encode()).digest()
        out.append(f"'sha256-{base64.b64encode(digest).decode()}'")
    return out


def dashboard_policy(html: str) -> str:
    """The Content-Security-Policy of a dashboard page with this HTML."""
    scripts = " ".join(["'self'", *inline_script_hashes(html)])
    return "; ".join([
        "default-src 'none'", f"script-src {scripts}", "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:", "connect-src 'self'", "base-uri 'none'", "form-action 'self'",
        "frame-ancestors 'none'",
    ])


class SecurityHeadersMiddleware:
    """ASGI middleware adding :data:`COMMON_HEADERS` everywhere and the CSP on ``pages``.

    Args:
        app: the wrapped ASGI app.
        pages: path -> HTML file whose policy that path's responses get (re-read when it changes).
    """

    def __init__(self, app: Callable, pages: dict[str, Path]):
        self.app, self.pages = app, pages
        self._cache: dict[str, tuple[float, str]] = {}

    def _policy(self, path: str) -> str | None:
        file = self.pages.get(path)
        if file is None:
            return None
        try:
            mtime = file.stat().st_mtime
        except OSError:
            return None
        cached = self._cache.get(path)
        if cached is None or cached[0] != mtime:
            cached = self._cache[path] = (mtime, dashboard_policy(file.read_text(encoding="utf-8")))
        return cached[1]

    async def __call__(self, scope: dict[str, Any], receive: Callable, send: Callable[[dict], Awaitable[None]]) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = dict(COMMON_HEADERS)
        policy = self._policy(scope["path"])
        if policy is not None:
            extra["content-security-policy"] = policy
            extra["x-frame-options"] = "DENY"

        async def with_headers(message: dict) -> None:
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", [])}
                message["headers"] = list(message.get("headers", [])) + [
                    (k.encode(), v.encode()) for k, v in extra.items() if k.encode() not in present]
            await send(message)

        await self.app(scope, receive, with_headers)
