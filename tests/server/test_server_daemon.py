"""`vitac serve` as a process: SIGTERM mid-trace stops cleanly; bad configs name their field."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import httpx
import numpy as np

from server_harness import TOKEN, auth, free_port, spawn_daemon, wait_healthy, wait_state
from vitac.runtime.episode import Episode, list_episodes


def test_sigterm_mid_trace_is_a_controlled_stop_with_the_episode_intact(tmp_path):
    """SIGTERM while tracing: exit 0, the run ends stopped (not faulted) and its file is complete."""
    port = free_port()
    episodes = tmp_path / "episodes"
    proc = spawn_daemon(port, episodes)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            wait_healthy(client, proc)
            assert client.post("/v1/tracing/start", json={"max_duration_s": 60}, headers=auth()).status_code == 202
            doc = wait_state(client, {"running"})
            while doc["step"] < 10:  # mid-trace: some policy steps have been taken
                doc = client.get("/v1/status").json()
                assert doc["state"] == "running", doc
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    files = list_episodes(episodes)
    assert len(files) == 1
    with Episode.open(files[0]) as ep:
        assert len(ep) >= 10
        kinds = [e.get("kind") for e in ep.events]
        assert "fault" not in kinds, ep.events


def test_check_config_names_the_field_and_file(tmp_path):
    """`vitac serve --check-config` exits 1 naming the bad field and the file, 0 for a good one."""
    bad = tmp_path / "robot.yaml"
    bad.write_text("backend: sim\napi:\n  port: 99999\n")
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "api.port" in r.stderr and str(bad) in r.stderr
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("backend: sim\nmodle: x.onnx\n")
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(unknown)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "modle" in r.stderr
    open_bind = tmp_path / "open.yaml"
    open_bind.write_text("backend: sim\napi:\n  host: 0.0.0.0\n")
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(open_bind)],
                       capture_output=True, text=True, timeout=60, env={k: v for k, v in os.environ.items()
                                                                          if k != "VITAC_API_TOKEN"})
    assert r.returncode == 1 and "api.host" in r.stderr
    good = tmp_path / "good.yaml"
    good.write_text("backend: sim\npolicy: expert\nsim:\n  object: towel\n")
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(good)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_example_robot_config_is_valid_and_sections_are_checked(tmp_path):
    """deploy/robot.example.yaml validates (with its files present); a bad controller key is named."""
    import yaml

    from conftest import REPO

    doc = yaml.safe_load((REPO / "deploy" / "robot.example.yaml").read_text())
    token = tmp_path / "token"
    token.write_text(TOKEN)
    model = tmp_path / "m.onnx"
    model.write_bytes(b"x")
    doc["api"]["token_file"], doc["model"] = str(token), str(model)
    from vitac.runtime.contact.calibration import SensorCalibration

    rng = np.random.default_rng(0)
    frames = rng.integers(90, 110, (3, 48, 64, 3), dtype=np.uint8)
    doc["robot"]["cameras"]["tactile"]["calibration"] = str(SensorCalibration.from_frames(frames, "t").save(
        tmp_path / "tactile.npz"))
    good = tmp_path / "robot.yaml"
    good.write_text(yaml.safe_dump(doc))
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(good)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    doc["controller"]["max_tcp_speed_mps"] = 5.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    missing = dict(doc, controller={k: v for k, v in doc["controller"].items() if k != "max_tcp_speed_mps"})
    missing["robot"] = {**doc["robot"], "cameras": {**doc["robot"]["cameras"],
                                                    "tactile": {**doc["robot"]["cameras"]["tactile"],
                                                                "calibration": str(tmp_path / "none.npz")}}}
    nocal = tmp_path / "nocal.yaml"
    nocal.write_text(yaml.safe_dump(missing))
    r2 = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(nocal)],
                        capture_output=True, text=True, timeout=60)
    assert r2.returncode != 0 and "robot.cameras.tactile.calibration" in r2.stderr, r2.stderr
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "controller.max_tcp_speed_mps" in r.stderr
