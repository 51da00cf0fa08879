"""A fake ABB IRC5 controller speaking Robot Web Services (RWS) 1.0 on loopback HTTP (a test peer).

It implements the part of RWS 1.0 that ``abb_robot_client.rws.RWS`` uses to read and write
RAPID persistent variables (``get_rapid_variable``/``set_rapid_variable``, hence the
``*_num`` variants ``EgmRobot.command_grippers`` calls):

- HTTP Digest authentication (RFC 2617, MD5, ``qop="auth"``) in the realm
  ``validusers@robapi.abb``: a request with neither a valid session cookie nor a valid
  Digest ``Authorization`` gets ``401`` and a fresh nonce; a verified request gets the
  ``-http-session-`` cookie, which then authenticates on its own, as on an IRC5;
- ``POST /rw/rapid/symbol/data/RAPID/{task}/{var}?action=set&json=1`` with the form body
  ``value=...`` stores the string -> ``204``;
- ``GET /rw/rapid/symbol/data/RAPID/{task}/{var}?json=1`` -> ``200``
  ``{"_embedded": {"_state": [{"_type": "rap-data", "value": ...}]}}``;
- unknown task or variable -> ``400`` with the RWS JSON error body
  ``{"_embedded": {"_type": "status", "status": {"code": -1073445865, "msg": ...}}}``,
  which the library turns into ``ABBException``; ``GET /logout`` ends the session -> ``204``.

Values are RAPID literals as strings ("10.0"), never parsed. Every request is recorded.
``delay_s`` holds every answer back (a controller that accepts the connection and hangs). It
binds 127.0.0.1 only: it is for tests, never a robot network.
"""
from __future__ import annotations

import hashlib
import json
import secrets
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit
from urllib.request import parse_http_list, parse_keqv_list

__all__ = ["FakeRwsController", "RWS_REALM", "SYMBOL_NOT_FOUND"]

#: The Digest realm of RWS 1.0 on an IRC5.
RWS_REALM = "validusers@robapi.abb"
#: RWS error code answered for an unknown RAPID symbol (0xC0048417).
SYMBOL_NOT_FOUND = -1073445865
_DATA = "/rw/rapid/symbol/data/RAPID/"
_COOKIE = "-http-session-"


def _md5(text: str) -> str:
    return hashlib.md5(text.encode()).hexdigest()


class _RwsHandler(BaseHTTPRequestHandler):
    """One HTTP/1.1 (keep-alive) connection to the fake controller."""

    protocol_version = "HTTP/1.1"
    timeout = 5.0  # [s] an idle keep-alive connection is dropped after this
    server: "FakeRwsController"

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - stdlib signature
        """Silence the default stderr access log."""

    def do_GET(self) -> None:
        self.server._handle(self)

    def do_POST(self) -> None:
        self.server._handle(self)

    def reply(self, status: int, body: bytes = b"", content_type: str = "application/json",
              headers: dict[str, str] | None = None) -> None:
        """Send one complete response (always with Content-Length and Content-Type)."""
        self.send_response(status)
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if body:
            self.wfile.write(body)


class FakeRwsController(ThreadingHTTPServer):
    """An RWS 1.0 server on 127.0.0.1 with an ephemeral port.

    Args:
        user: the accepted user name (ABB default "Default User").
        password: its password (ABB default "robotics").
        variables: (task, var) -> initial value of the RAPID symbols that exist; default
            ``gripper_target`` = "0" in YuMi's motion tasks T_ROB_L and T_ROB_R.

    Attributes:
        values: (task, var) -> the current value string.
        requests: every request as (method, path with query, form body).
        statuses: the status answered to each request, in the same order.
        authorizations: each request's ``Authorization`` header (None when absent).
        delay_s: every answer is sent this long after the request arrived [s] (0 = at once).
    """

    daemon_threads = True

    def __init__(self, user: str = "Default User", password: str = "robotics",
                 variables: dict[tuple[str, str], str] | None = None):
        super().__init__(("127.0.0.1", 0), _RwsHandler)
        self.user, self.password = user, password
        if variables is None:
            variables = {("T_ROB_L", "gripper_target"): "0", ("T_ROB_R", "gripper_target"): "0"}
        self.values: dict[tuple[str, str], str] = dict(variables)
        self.requests: list[tuple[str, str, dict[str, str]]] = []
        self.statuses: list[int] = []
        self.authorizations: list[str | None] = []
        self._nonces: set[str] = set()
        self._sessions: set[str] = set()
        self._opaque = secrets.token_hex(16)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.delay_s = 0.0

    @property
    def url(self) -> str:
        """The base URL to give ``RWS`` ("http://127.0.0.1:PORT")."""
        return f"http://127.0.0.1:{self.server_address[1]}"

    def start(self) -> "FakeRwsController":
        """Serve on a background thread; returns self."""
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="fake-rws", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving, join the thread and close the listening socket."""
        if self._thread is not None:
            self.shutdown()
            self._thread.join()
            self._thread = None
        self.server_close()

    def __enter__(self) -> "FakeRwsController":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ protocol
    def _digest_ok(self, header: str | None, method: str, uri: str) -> bool:
        """Whether ``header`` is a valid RFC 2617 Digest (MD5, qop=auth) for this request."""
        if not header or not header.lower().startswith("digest "):
            return False
        f = parse_keqv_list(parse_http_list(header[7:]))
        if (f.get("username") != self.user or f.get("realm") != RWS_REALM or f.get("uri") != uri
                or f.get("nonce") not in self._nonces or f.get("qop") != "auth"
                or f.get("algorithm", "MD5").upper() != "MD5" or f.get("opaque", self._opaque) != self._opaque):
            return False
        ha1 = _md5(f"{self.user}:{RWS_REALM}:{self.password}")
        ha2 = _md5(f"{method}:{uri}")
        want = _md5(f"{ha1}:{f['nonce']}:{f.get('nc', '')}:{f.get('cnonce', '')}:auth:{ha2}")
        return secrets.compare_digest(want, f.get("response", ""))

    def _handle(self, h: _RwsHandler) -> None:
        length = int(h.headers.get("Content-Length") or 0)
        raw = h.rfile.read(length).decode() if length else ""
        body = {k: v[0] for k, v in parse_qs(raw, keep_blank_values=True).items()}
        auth = h.headers.get("Authorization")
        cookies = dict(c.strip().split("=", 1) for c in (h.headers.get("Cookie") or "").split(";") if "=" in c)
        with self._lock:
            self.requests.append((h.command, h.path, body))
            self.authorizations.append(auth)
            status, out, ctype, headers = self._route(h.command, h.path, body, auth, cookies.get(_COOKIE))
            self.statuses.append(status)
        if self.delay_s > 0:
            time.sleep(self.delay_s)
        try:
            h.reply(status, out, ctype, headers)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the client gave up waiting (its timeout)

    def _route(self, method: str, uri: str, body: dict[str, str], auth: str | None,
               session: str | None) -> tuple[int, bytes, str, dict[str, str]]:
        headers: dict[str, str] = {}
        if session not in self._sessions:
            if not self._digest_ok(auth, method, uri):
                nonce = secrets.token_hex(16)
                self._nonces.add(nonce)
                challenge = (f'Digest realm="{RWS_REALM}", qop="auth", nonce="{nonce}", '
                             f'opaque="{self._opaque}", algorithm=MD5')
                return 401, b"401 Unauthorized", "text/plain", {"WWW-Authenticate": challenge}
            session = secrets.token_hex(16)
            self._sessions.add(session)
            headers["Set-Cookie"] = f"{_COOKIE}={session}; Path=/; HttpOnly"
        parts = urlsplit(uri)
        query = {k: v[0] for k, v in parse_qs(parts.query).items()}
        if parts.path == "/logout":
            self._sessions.discard(session)
            return 204, b"", "application/json", headers
        if not parts.path.startswith(_DATA) or parts.path[len(_DATA):].count("/") != 1:
            return self._error(404, f"no such resource {parts.path}", headers)
        task, var = parts.path[len(_DATA):].split("/")
        if (task, var) not in self.values:
            return self._error(400, f"RAPID symbol not found: RAPID/{task}/{var}", headers)
        if method == "POST" and query.get("action") == "set" and "value" in body:
            self.values[(task, var)] = body["value"]
            return 204, b"", "application/json", headers
        if method == "GET" and "action" not in query:
            state = {"_type": "rap-data", "_title": f"RAPID/{task}/{var}", "value": self.values[(task, var)]}
            return 200, self._json({"_embedded": {"_type": "rap-data", "_state": [state]}}), "application/json", headers
        return self._error(400, f"unsupported {method} {uri}", headers)

    def _json(self, doc: dict) -> bytes:
        doc = {"_links": {"base": {"href": self.url + _DATA}}, **doc}
        return json.dumps(doc).encode()

    def _error(self, status: int, msg: str, headers: dict[str, str]) -> tuple[int, bytes, str, dict[str, str]]:
        err = {"_embedded": {"_type": "status", "status": {"code": SYMBOL_NOT_FOUND, "msg": msg}}}
        return status, self._json(err), "application/json", headers
