"""Bring-up over HTTP: home, park, the pre-trace and a start with ``pretrace`` (real uvicorn, simulator)."""
from __future__ import annotations

import httpx
import pytest

from server_harness import auth, running_server, sim_config, wait_state


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    config = sim_config(tmp_path_factory.mktemp("episodes"))
    with running_server(config) as (base, controller):
        with httpx.Client(base_url=base, timeout=120) as client:
            yield client, controller


def test_motions_need_the_token(server):
    client, _ = server
    for path in ("/v1/robot/home", "/v1/robot/park", "/v1/robot/prepare"):
        assert client.post(path).status_code == 401


def test_home_then_prepare_then_a_start_with_pretrace(server):
    """home -> 200 with the move's report; prepare -> every step ok; a start with pretrace runs the sequence
    on a fresh staged scene, then traces (202, running)."""
    client, controller = server
    r = client.post("/v1/robot/home", headers=auth())
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["ok"] and doc["what"] == "home" and doc["steps"][0]["name"] == "move"
    assert doc["steps"][0]["data"]["max_tcp_speed_mps"] <= 0.1 + 1e-9
    r = client.post("/v1/robot/prepare", headers=auth())
    assert r.status_code == 200, r.text
    assert [s["name"] for s in r.json()["steps"]] == ["open", "move", "reference", "close", "contact"]
    r = client.post("/v1/tracing/start", json={"pretrace": True, "max_duration_s": 2.0}, headers=auth())
    assert r.status_code == 202, r.text
    assert controller.last_bringup.ok and controller.last_bringup.what == "pre-trace"
    wait_state(client, {"completed", "stopped"})


def test_a_refused_motion_is_422_with_the_step_report(server):
    """A park posture that drives the left gripper into the body: 422, the pair named, nothing moved."""
    client, controller = server
    wait_state(client, {"idle", "completed", "stopped"})
    q = controller.kin.ready_posture()
    q[2] += 1.2
    old = controller.config.bringup.park_joints_rad
    controller.config.bringup.park_joints_rad = tuple(q.tolist())
    try:
        r = client.post("/v1/robot/park", headers=auth())
    finally:
        controller.config.bringup.park_joints_rad = old
    assert r.status_code == 422, r.text
    step = r.json()["steps"][0]
    assert not step["ok"] and step["data"]["check"] == "collision" and "body" in step["detail"]
