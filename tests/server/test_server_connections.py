"""Idle and slow peers cannot take the daemon down: connections are capped and timed out,
the API keeps answering, and repeated log records are rate-limited."""
from __future__ import annotations

import io
import logging
import socket
import statistics
import time

import httpx
import pytest

from server_harness import running_app, sim_config
from vitac.server.logs import RepeatLimiter

CAP = 120
IDLE_PEERS = 200  # more than the cap: the oldest idle ones are closed to make room
HEAD_TIMEOUT_S = 1.5


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    config = sim_config(tmp_path_factory.mktemp("episodes"),
                        api={"max_connections": CAP, "header_timeout_s": HEAD_TIMEOUT_S})
    with running_app(config) as running:
        yield running


def _connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setblocking(False)
    return s


def _closed_by_server(s: socket.socket) -> bool:
    try:
        return s.recv(1) == b""
    except BlockingIOError:
        return False
    except OSError:
        return True


def _health_latencies_ms(base: str, n: int = 10) -> list[float]:
    out = []
    for _ in range(n):
        with httpx.Client(base_url=base, timeout=5) as client:  # a fresh connection each time
            t = time.perf_counter()
            r = client.get("/v1/health")
            out.append((time.perf_counter() - t) * 1e3)
            assert r.status_code == 200, r.text
    return out


def test_idle_peers_over_the_cap_leave_the_api_answering(guarded, caplog):
    """With more idle peers than the cap, the open connections stay at the cap (oldest idle
    closed), GET /v1/health on a new connection answers in under 100 ms, and nothing floods the log."""
    port = int(guarded.base.rsplit(":", 1)[1])
    caplog.set_level(logging.INFO)
    peers = [_connect(port) for _ in range(IDLE_PEERS)]
    try:
        deadline = time.monotonic() + 5
        while guarded.limits.evicted < IDLE_PEERS - CAP and time.monotonic() < deadline:
            time.sleep(0.05)
        assert guarded.limits.evicted >= IDLE_PEERS - CAP
        assert len(guarded.limits.idle) <= CAP
        latencies = _health_latencies_ms(guarded.base)
        assert statistics.median(latencies) < 100.0, latencies
        assert sum(_closed_by_server(s) for s in peers[:IDLE_PEERS - CAP]) == IDLE_PEERS - CAP
    finally:
        for s in peers:
            s.close()
    assert len(caplog.records) < 20, [r.getMessage() for r in caplog.records[:5]]


def test_a_connection_without_a_complete_head_is_closed_after_the_timeout(guarded):
    """A peer that sends nothing, and one that dribbles its request head, are both closed
    within the head timeout (data arriving does not reset it)."""
    port = int(guarded.base.rsplit(":", 1)[1])
    silent, dribbler = _connect(port), _connect(port)
    try:
        head = b"GET /v1/health HTTP/1.1\r\nHost: x\r\nX-Slow: "
        dribbler.sendall(head)
        start = time.monotonic()
        silent_closed = dribbler_closed = False
        while time.monotonic() - start < HEAD_TIMEOUT_S + 3 and not (silent_closed and dribbler_closed):
            silent_closed = silent_closed or _closed_by_server(silent)
            try:
                dribbler.send(b"a")
            except OSError:
                dribbler_closed = True
            dribbler_closed = dribbler_closed or _closed_by_server(dribbler)
            time.sleep(0.2)
        waited = time.monotonic() - start
        assert silent_closed and dribbler_closed, (silent_closed, dribbler_closed)
        assert waited < HEAD_TIMEOUT_S + 2.5, waited
        assert guarded.limits.timed_out >= 2
    finally:
        silent.close()
        dribbler.close()


def test_keep_alive_client_is_not_cut_while_it_sends_requests(guarded):
    """A client making requests on one keep-alive connection for longer than the head
    timeout keeps that connection (the timeout is per request head, not per connection)."""
    port = int(guarded.base.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        end, answered = time.monotonic() + HEAD_TIMEOUT_S * 1.5, 0
        while time.monotonic() < end:
            s.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\n\r\n")
            reply = b""
            while not reply.endswith(b"}"):
                chunk = s.recv(4096)
                assert chunk, f"connection closed after {answered} answers"
                reply += chunk
            assert reply.startswith(b"HTTP/1.1 200"), reply[:80]
            answered += 1
            time.sleep(0.1)
    assert answered >= 10


def test_repeated_tracebacks_become_one_summary_per_interval(monkeypatch):
    """10,000 identical error records with a traceback: `burst` lines, then one line with the
    count of those suppressed once the interval has passed."""
    now = [100.0]
    monkeypatch.setattr("vitac.server.logs.time.monotonic", lambda: now[0])
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.addFilter(RepeatLimiter(burst=5, interval_s=10.0))
    logger = logging.getLogger("test.repeat")
    logger.propagate, logger.handlers = False, [handler]
    try:
        for _ in range(10_000):
            try:
                raise OSError(24, "Too many open files")
            except OSError:
                logger.exception("socket.accept() out of system resource")
        now[0] += 11.0
        logger.error("socket.accept() out of system resource", exc_info=OSError(24, "x"))
        logger.error("another message")
    finally:
        logger.handlers = []
    lines = [ln for ln in stream.getvalue().splitlines() if "socket.accept()" in ln]
    assert len(lines) == 6, lines
    assert "[9995 similar suppressed in the last 11 s]" in lines[-1]
    assert "another message" in stream.getvalue()


def test_the_daemon_outlives_more_idle_peers_than_its_descriptor_limit(tmp_path):
    """`vitac serve` started with a soft RLIMIT_NOFILE of 1024 and flooded by 1,100 idle
    connections (the issue's reproduction: no answer and ~85 MB of log a minute before) still
    answers /v1/health within 100 ms, and its log grows by almost nothing."""
    import os
    import resource
    import subprocess
    import sys

    from server_harness import TOKEN, free_port

    def soft_1024() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (1024, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))

    port, log = free_port(), tmp_path / "daemon.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "vitac", "serve", "--sim", "--policy", "expert", "--port",
                                 str(port), "--episodes-dir", str(tmp_path / "episodes")], stdout=out,
                                stderr=subprocess.STDOUT, env=dict(os.environ, VITAC_API_TOKEN=TOKEN),
                                preexec_fn=soft_1024)
    peers: list[socket.socket] = []
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(base + "/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-2000:]
            time.sleep(0.2)
        size0 = log.stat().st_size
        peers = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(1100)]
        time.sleep(0.5)
        latencies = _health_latencies_ms(base)
        assert statistics.median(latencies) < 100.0, latencies
        time.sleep(1.0)
        assert log.stat().st_size - size0 < 10_000, log.read_text()[-2000:]
    finally:
        for s in peers:
            s.close()
        proc.terminate()
        proc.wait(30)


def test_the_descriptor_budget_is_raised_or_refused(monkeypatch):
    """A low soft limit is raised to what the cap needs; a hard limit too low for it is a
    ConfigError naming api.max_connections."""
    from vitac.runtime.errors import ConfigError
    from vitac.server import connections

    calls = []
    monkeypatch.setattr(connections.resource, "getrlimit", lambda _: (1024, 4096))
    monkeypatch.setattr(connections.resource, "setrlimit", lambda _, lim: calls.append(lim))
    assert connections.ensure_descriptor_budget(1000) == connections.descriptors_needed(1000)
    assert calls == [(connections.descriptors_needed(1000), 4096)]
    with pytest.raises(ConfigError) as e:
        connections.ensure_descriptor_budget(5000)
    assert e.value.field == "api.max_connections" and "4096" in str(e.value)
