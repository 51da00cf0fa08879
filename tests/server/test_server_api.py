"""The REST API against a real uvicorn server on loopback around the simulated controller."""
from __future__ import annotations

import threading
import time

import httpx
import pytest

from server_harness import TOKEN, auth, running_server, sim_config, wait_state
from vitac.runtime.errors import ConfigError
from vitac.server.auth import resolve_token
from vitac.server.config import ApiConfig
from vitac.server.daemon import check_bind


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    config = sim_config(tmp_path_factory.mktemp("episodes"))
    with running_server(config) as (base, controller):
        with httpx.Client(base_url=base, timeout=30) as client:
            yield client, controller


def test_health_and_status_need_no_token(server):
    """GET /v1/health and /v1/status answer without credentials."""
    client, _ = server
    assert client.get("/v1/health").json()["status"] == "ok"
    assert client.get("/v1/status").json()["state"] in {"idle", "completed", "stopped"}


def test_state_changing_calls_need_the_token(server):
    """No token -> 401, wrong token -> 403, for start, stop, reset and the streams."""
    client, _ = server
    for method, path in (("POST", "/v1/tracing/start"), ("POST", "/v1/tracing/stop"),
                         ("POST", "/v1/faults/reset"), ("GET", "/v1/stream/top.mjpg")):
        assert client.request(method, path, json={} if method == "POST" else None).status_code == 401
        r = client.request(method, path, json={} if method == "POST" else None,
                           headers={"Authorization": "Bearer wrong-token-wrong-token"})
        assert r.status_code == 403


def test_bad_start_body_is_422_naming_the_field(server):
    """A completion threshold above 1 is refused with the field named."""
    client, _ = server
    r = client.post("/v1/tracing/start", json={"completion_threshold": 1.5}, headers=auth())
    assert r.status_code == 422
    assert "completion_threshold" in r.text


def test_start_without_a_body_uses_the_defaults(server):
    """POST /v1/tracing/start with no body, and with an empty one, starts a trace (202), not 422."""
    client, _ = server
    for kwargs in ({}, {"content": b"", "headers": {**auth(), "Content-Type": "application/json"}}):
        r = client.post("/v1/tracing/start", **({"headers": auth()} | kwargs))
        assert r.status_code == 202, r.text
        wait_state(client, {"running"})
        assert client.post("/v1/tracing/stop", headers=auth()).status_code == 200
        wait_state(client, {"stopped", "completed"})


def test_trace_over_http_start_conflict_stop_and_label(server):
    """Start -> running; a second start -> 409 with the state; stop is idempotent; the run is an
    episode that can be labelled."""
    client, _ = server
    r = client.post("/v1/tracing/start", json={"object_label": "cable", "max_duration_s": 30}, headers=auth())
    assert r.status_code == 202, r.text
    episode_id = r.json()["episode_id"]
    wait_state(client, {"running"})
    again = client.post("/v1/tracing/start", json={}, headers=auth())
    assert again.status_code == 409 and again.json()["state"] == "running"
    deadline = time.monotonic() + 60  # a run stopped before its first frame leaves no file (by design)
    while (client.get("/v1/status").json().get("step") or 0) < 2:
        assert time.monotonic() < deadline, "the trace recorded no step"
        time.sleep(0.02)
    assert client.post("/v1/tracing/stop", headers=auth()).status_code == 200
    wait_state(client, {"stopped", "completed"})
    assert client.post("/v1/tracing/stop", headers=auth()).status_code == 200
    ids = [e["id"] for e in client.get("/v1/episodes").json()]
    assert episode_id in ids
    r = client.put(f"/v1/episodes/{episode_id}/outcome", json={"outcome": "early_stopping", "notes": "stopped by test"},
                   headers=auth())
    assert r.status_code == 200, r.text
    assert client.get(f"/v1/episodes/{episode_id}").json()["label"]["outcome"] == "early_stopping"
    assert client.put(f"/v1/episodes/{episode_id}/outcome", json={"outcome": "great"}, headers=auth()).status_code == 422
    assert client.get("/v1/episodes/does-not-exist").status_code == 404


def test_parallel_starts_exactly_one_wins(server):
    """Eight simultaneous starts: exactly one 202, the rest 409."""
    client, _ = server
    wait_state(client, {"idle", "stopped", "completed"})
    codes: list[int] = []
    barrier = threading.Barrier(8)

    def go():
        with httpx.Client(base_url=str(client.base_url), timeout=30) as c:
            barrier.wait()
            codes.append(c.post("/v1/tracing/start", json={}, headers=auth()).status_code)

    threads = [threading.Thread(target=go) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [202] + [409] * 7
    client.post("/v1/tracing/stop", headers=auth())
    wait_state(client, {"stopped", "completed"})


def test_events_and_mjpeg_deliver(server):
    """SSE delivers controller events during a trace; MJPEG delivers JPEG parts."""
    client, _ = server
    wait_state(client, {"idle", "stopped", "completed"})
    with httpx.Client(base_url=str(client.base_url), timeout=30) as c:
        with c.stream("GET", "/v1/events") as events:
            assert client.post("/v1/tracing/start", json={}, headers=auth()).status_code == 202
            kinds = []
            for line in events.iter_lines():
                if line.startswith("event: "):
                    kinds.append(line[7:])
                if len(kinds) >= 2:
                    break
            assert kinds
        with c.stream("GET", "/v1/stream/tactile.mjpg", params={"token": TOKEN}) as mj:
            assert mj.headers["content-type"].startswith("multipart/x-mixed-replace")
            data = b""
            for chunk in mj.iter_bytes():
                data += chunk
                if b"\xff\xd9" in data:
                    break
            assert b"Content-Type: image/jpeg" in data and b"\xff\xd8" in data
    client.post("/v1/tracing/stop", headers=auth())
    wait_state(client, {"stopped", "completed"})


def test_metrics_expose_state(server):
    """GET /metrics is Prometheus text with the state gauge."""
    client, _ = server
    text = client.get("/metrics").text
    assert "vitac_state{" in text and "vitac_traces_started_total" in text


def test_token_sources_and_bind_rule(tmp_path, monkeypatch):
    """The token comes from config, else the environment, else a file; non-loopback needs one."""
    assert resolve_token(ApiConfig(token=TOKEN), {})[1] == "config"
    assert resolve_token(ApiConfig(), {"VITAC_API_TOKEN": TOKEN}) == (TOKEN, "env")
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    assert resolve_token(ApiConfig(token_file=f), {}) == (TOKEN, "file")
    f.write_text("")
    with pytest.raises(ConfigError):
        resolve_token(ApiConfig(token_file=f), {})
    config = sim_config(tmp_path, api={"host": "0.0.0.0", "token": None})
    with pytest.raises(ConfigError) as e:
        check_bind(config, None)
    assert e.value.field == "api.host"
