"""Recording over HTTP with the simulated operator: start -> (operator done) -> review -> save / discard."""
from __future__ import annotations

import time

import httpx
import pytest

from server_harness import auth, running_server, sim_config, wait_state


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    episodes = tmp_path_factory.mktemp("episodes")
    # the API's behaviour under test, not the frame rate of a shared CI box: the gate's rate limits relaxed
    config = sim_config(episodes, teleop={"recording": {"max_duration_s": 3.0, "min_duration_s": 1.0,
                                                        "min_rate_fraction": 0.3, "max_dropped_fraction": 0.7}})
    with running_server(config) as (base, controller):
        with httpx.Client(base_url=base, timeout=120) as client:
            yield client, controller, episodes


def _review(client, timeout_s: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while (doc := client.get("/v1/recording/status").json())["state"] == "recording":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    return doc


def test_recording_needs_the_token_and_excludes_tracing(server):
    client, _, _ = server
    for path in ("/v1/recording/start", "/v1/recording/stop", "/v1/recording/save", "/v1/recording/discard"):
        assert client.post(path).status_code == 401
    assert client.get("/v1/recording/status").json()["state"] in ("none", "idle", "done")
    r = client.post("/v1/recording/start", json={"object": "cable", "operator": "ada", "episodes": 2},
                    headers=auth())
    assert r.status_code == 202, r.text
    trace = client.post("/v1/tracing/start", json={}, headers=auth())
    assert trace.status_code == 409 and trace.json()["state"] == "running"
    doc = _review(client)
    assert doc["state"] == "review" and doc["gate"]["ok"], doc["gate"]
    r = client.post("/v1/recording/discard", headers=auth())
    assert r.status_code == 200 and r.json()["discarded"] == 1


def test_a_saved_episode_is_labelled_and_kept(server):
    client, _, episodes = server
    wait_state(client, {"idle", "stopped", "completed"})
    r = client.post("/v1/recording/start", json={"object": "cable", "operator": "ada", "episodes": 2},
                    headers=auth())
    assert r.status_code == 202, r.text
    assert client.post("/v1/recording/save", headers=auth()).status_code == 409  # still recording
    _review(client)
    r = client.post("/v1/recording/save", headers=auth())
    assert r.status_code == 200, r.text
    name = r.json()["path"]
    from vitac.runtime.episode import Episode

    with Episode.open(episodes / name) as ep:
        assert ep.labels is not None and ep.meta.extra["source"] == "teleoperation"
        assert ep.meta.extra["operator"] == "ada"
    assert client.get("/v1/recording/status").json()["saved"] == 1
