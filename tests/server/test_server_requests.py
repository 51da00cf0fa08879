"""Request bodies and parameters: refused unread when too big or unauthenticated, numbers are
numbers, 422s always serialise and never echo a body, tokens stay out of URLs, the dashboard
has a Content-Security-Policy."""
from __future__ import annotations

import base64
import hashlib
import json
import re
import socket
import time

import httpx
import pytest

from server_harness import TOKEN, auth, running_app, sim_config
from vitac.server.main import STATIC

BIG = 20_000_000  # announced, never sent


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    config = sim_config(tmp_path_factory.mktemp("episodes"), api={"body_timeout_s": 1.0})
    with running_app(config) as running:
        with httpx.Client(base_url=running.base, timeout=10) as client:
            yield client, running


def _raw_reply(base: str, head: bytes, timeout_s: float = 3.0) -> tuple[int, bytes, float]:
    """Send only ``head`` (no body) and read the reply: (status, whole reply, seconds taken)."""
    port = int(base.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as s:
        t = time.monotonic()
        s.sendall(head)
        reply = b""
        try:
            while True:
                chunk = s.recv(65536)
                if not chunk:
                    break
                reply += chunk
        except socket.timeout:
            pass
        took = time.monotonic() - t
    assert reply.startswith(b"HTTP/1.1 "), f"no reply within {timeout_s} s: {reply[:80]!r}"
    return int(reply[9:12]), reply, took


def _head(method: str, path: str, length: int | None = None, token: str | None = None,
          chunked: bool = False) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", "Content-Type: application/json"]
    if length is not None:
        lines.append(f"Content-Length: {length}")
    if chunked:
        lines.append("Transfer-Encoding: chunked")
    if token:
        lines.append(f"Authorization: Bearer {token}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def test_a_big_body_without_the_token_is_refused_unread(server):
    """20 MB announced without the token: 401 at once (the body is never sent, so a server
    that read it first could not answer), and the connection is closed."""
    _, running = server
    for method, path in (("POST", "/v1/tracing/start"), ("PUT", "/v1/episodes/x/outcome")):
        code, reply, took = _raw_reply(running.base, _head(method, path, BIG))
        assert code == 401 and took < 2.0, (reply[:200], took)
        assert b"connection: close" in reply.lower()
    code, _, _ = _raw_reply(running.base, _head("POST", "/v1/tracing/start", BIG, token="wrong-token-wrong-token"))
    assert code == 403


def test_a_big_body_with_the_token_is_413_unread(server):
    """20 MB announced with the token: 413 at once; a chunked body growing past the limit: 413;
    a 100 kB body actually sent: 413 with a short reply (never echoed back)."""
    client, running = server
    code, reply, took = _raw_reply(running.base, _head("POST", "/v1/tracing/start", BIG, token=TOKEN))
    assert code == 413 and took < 2.0, reply[:200]
    assert b"exceeds the limit" in reply
    chunk = b"x" * 70_000
    head = _head("POST", "/v1/tracing/start", token=TOKEN, chunked=True)
    code, reply, _ = _raw_reply(running.base, head + f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
    assert code == 413, reply[:200]
    r = client.post("/v1/tracing/start", content=b'{"object_label": "' + b"a" * 100_000 + b'"}',
                    headers={**auth(), "Content-Type": "application/json"})
    assert r.status_code == 413 and len(r.content) < 500


def test_a_body_that_never_completes_is_408(server):
    """A body announced as 100 bytes of which 10 arrive: 408 after the body timeout (1 s here)."""
    _, running = server
    code, reply, took = _raw_reply(running.base, _head("POST", "/v1/tracing/start", 100, token=TOKEN)
                                   + b'{"object_', timeout_s=5.0)
    assert code == 408 and 0.9 < took < 3.0, (reply[:200], took)


def test_a_bad_body_under_the_limit_is_a_short_422(server):
    """A 60 kB invalid body with the token: 422 naming the field, the input cut short."""
    client, _ = server
    r = client.post("/v1/tracing/start", json={"object_label": "a" * 60_000}, headers=auth())
    assert r.status_code == 422
    assert len(r.content) < 2000 and "object_label" in r.text


@pytest.mark.parametrize("body, field", [
    (b'{"completion_threshold": NaN}', "completion_threshold"),
    (b'{"completion_threshold": Infinity}', "completion_threshold"),
    (b'{"max_duration_s": -Infinity}', "max_duration_s"),
    (b'{"completion_threshold": true}', "completion_threshold"),
    (b'{"completion_threshold": "0.5"}', "completion_threshold"),
    (b'{"max_duration_s": "30"}', "max_duration_s"),
    (b'{"object_label": "\\ud800"}', "object_label"),
    (b'{"object_label": 5}', "object_label"),
    (b'{"\\udcff": 1}', "body"),  # a key that is no valid text: the body is named
])
def test_non_numbers_and_bad_text_are_a_serialisable_422(server, body, field):
    """NaN, ±Infinity, booleans, numeric strings and lone surrogates: 422 (never 500), a JSON
    body that strict parsers accept, naming the field."""
    client, _ = server
    r = client.post("/v1/tracing/start", content=body, headers={**auth(), "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    doc = json.loads(r.content.decode("utf-8"), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert any(field in "/".join(map(str, d["loc"])) for d in doc["detail"]), doc


@pytest.mark.parametrize("body", [
    b'{"outcome": "success", "completion_ratio": NaN}',
    b'{"outcome": "success", "completion_ratio": true}',
    b'{"outcome": "success", "notes": "\\udfff"}',
    b'{"outcome": "success", "labelled_by": 7}',
])
def test_outcome_body_is_strict_too(server, body):
    """The outcome label body refuses non-finite, boolean and surrogate values with a 422."""
    client, _ = server
    r = client.put("/v1/episodes/x/outcome", content=body, headers={**auth(), "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    json.loads(r.content.decode("utf-8"))


def test_a_token_in_the_url_is_refused_on_mutating_calls(server):
    """?token= on POST/PUT: 401 saying to use the header; the header works; GET streams may
    still take ?token= (an <img> cannot send headers)."""
    client, _ = server
    for method, path in (("POST", "/v1/tracing/stop"), ("POST", "/v1/faults/reset"),
                         ("PUT", "/v1/episodes/x/outcome")):
        r = client.request(method, path, params={"token": TOKEN}, json={"outcome": "success"})
        assert r.status_code == 401, r.text
        assert "Authorization header" in r.json()["detail"]
    assert client.post("/v1/tracing/stop", headers=auth()).status_code == 200
    r = client.get("/v1/model", params={"token": TOKEN})
    assert r.status_code in (200, 404)  # anonymous GETs ignore it
    with client.stream("GET", "/v1/stream/top.mjpg", params={"token": TOKEN}) as mj:
        assert mj.status_code == 200


def test_dashboard_has_a_content_security_policy_allowing_only_its_own_script(server):
    """GET / carries a CSP whose script-src is 'self' plus the hash of the inline script
    (no 'unsafe-inline'); every response has nosniff and no-referrer."""
    client, _ = server
    r = client.get("/")
    csp = r.headers["content-security-policy"]
    script_src = next(d for d in csp.split("; ") if d.startswith("script-src"))
    assert "unsafe-inline" not in script_src and "default-src 'none'" in csp
    html = (STATIC / "index.html").read_text(encoding="utf-8")
    for body in re.findall(r"<script>(.*?)</script>", html, re.DOTALL):
        digest = base64.b64encode(hashlib.sha256(body.encode()).digest()).decode()
        assert f"'sha256-{digest}'" in script_src
    assert r.headers["x-frame-options"] == "DENY"
    health = client.get("/v1/health")
    assert health.headers["x-content-type-options"] == "nosniff"
    assert health.headers["referrer-policy"] == "no-referrer"
    assert "content-security-policy" not in health.headers
