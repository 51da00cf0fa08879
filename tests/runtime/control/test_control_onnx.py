"""The loop with an exported ``small`` ONNX model: it runs, stops and records (and preprocessing is applied)."""
from __future__ import annotations

import numpy as np
import pytest
from control_fixtures import IMAGE, TACTILE
from small_model import export_small_model

from vitac.runtime.control import ControllerState, TraceParams, build_sim_controller
from vitac.runtime.episode import Episode

pytest.importorskip("torch", reason="exporting the test model needs the [train] extra")


@pytest.fixture(scope="module")
def small_onnx(tmp_path_factory):
    """A small random-init model exported to ONNX, centred on the cable scene's start state."""
    root = tmp_path_factory.mktemp("onnx")
    probe = build_sim_controller("cable", policy="expert", episodes_dir=root / "probe", realtime=False,
                                 image_size=IMAGE, tactile_size=TACTILE)
    state = probe.plant.robot.read_state()
    start = np.concatenate([probe.kin.ee_pose(state.joint_positions), state.gripper])
    probe.close()
    return export_small_model(root / "small.onnx", start)


def test_exported_small_model_runs_stops_and_records(tmp_path, small_onnx):
    """OnnxPolicy in the loop: inference on preprocessed frames, a controlled stop, an episode with predictions."""
    c = build_sim_controller("cable", model=small_onnx, episodes_dir=tmp_path, realtime=False, image_size=IMAGE,
                             tactile_size=TACTILE, config={"sim_inference_latency_s": 0.1},
                             onnx_config={"providers": ["cpu"], "warmup_runs": 1})
    assert c.model_metadata()["chunk_size"] == c.policy.chunk_size
    s = c.run_episode(TraceParams(max_duration_s=2.0), timeout=120)
    # Random weights predict random wrist orientations (quaternions are not normalised by the
    # statistics), so the run may end in a safety stop; it must never be an internal or policy error.
    if s.state == ControllerState.FAULT:
        assert s.fault.kind.value in ("contact_lost", "ik_failure", "workspace_limit", "low_manipulability",
                                      "collision"), s.fault
    else:
        assert s.state in (ControllerState.STOPPED, ControllerState.COMPLETED)
    assert s.steps >= 10
    ep = Episode.open(s.path)
    assert len(ep) >= s.steps
    assert ep.meta.extra["model"]["chunk_size"] == c.policy.chunk_size
    assert np.all(np.isfinite(ep.action)) and ep.outcome["stop_reason"] == s.stop_reason
    assert s.timing["inference_ms_median"] > 0 and s.timing["starved_steps"] == 0
    assert ep.images("top").shape[1:] == (IMAGE, IMAGE, 3)  # raw frames recorded, not the model's input size
    c.close()


def test_replay_reproduces_the_runs_predictions_and_reports_errors(tmp_path, small_onnx, capsys):
    """`vitac replay` on the run's own episode: finite action/completion errors, recorded predictions reproduced."""
    import json

    from vitac.cli import main

    c = build_sim_controller("cable", model=small_onnx, episodes_dir=tmp_path, realtime=False, image_size=IMAGE,
                             tactile_size=TACTILE, config={"sim_inference_latency_s": 0.1},
                             onnx_config={"providers": ["cpu"], "warmup_runs": 1})
    s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=120)
    c.close()
    code = main(["replay", str(s.path), "--model", str(small_onnx), "--every", "4", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] >= 5 and doc["state_space"] == "cartesian"
    for key in ("right_position_chunk_m", "right_rotation_chunk_rad", "gripper_chunk_m"):
        assert np.isfinite(doc["errors"][key]["mean"])
    assert doc["reproduction"]["completion_abs"]["max"] < 0.05


def test_bench_control_prints_one_json_document_with_every_mode(small_onnx, capsys):
    """`vitac bench control --json` (1 s per mode): one JSON document with the async (process and
    thread) and sync figures."""
    import json

    from vitac.cli import main

    assert main(["bench", "control", "--model", str(small_onnx), "--repeats", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = {r["name"] for r in doc["results"]}
    for mode in ("async_process", "async_thread", "sync"):
        for fig in ("servo_period", "servo_period_deviation", "max_gap", "gaps_over_1.5_periods"):
            assert f"{mode}_{fig}" in names
    assert doc["bench"] == "control" and doc["config"]["seconds_per_mode"] == 1.0
    speeds = {r["name"]: r["median"] for r in doc["results"] if r["name"].startswith("streamed_tcp_speed_max_")}
    assert len(speeds) == 4 and max(speeds.values()) <= 0.4 * (1 + 1e-6)  # both requests, both TCPs
    assert "stream_guard_cost_per_tick" in names


def test_a_start_frame_model_sees_each_runs_first_frame_beside_the_current_one(tmp_path, capsys):
    """``policy.top_start_frame``: every inference of a run gets ``[current | the run's first frame]``,
    a new run takes its own first frame, and `vitac replay` (frame 0 of the episode) reproduces the run."""
    import json

    from vitac.cli import main

    probe = build_sim_controller("cable", policy="expert", episodes_dir=tmp_path / "probe", realtime=False,
                                 image_size=IMAGE, tactile_size=TACTILE)
    state = probe.plant.robot.read_state()
    start = np.concatenate([probe.kin.ee_pose(state.joint_positions), state.gripper])
    probe.close()
    model = export_small_model(tmp_path / "start.onnx", start, {"policy.top_start_frame": True})
    c = build_sim_controller("cable", model=model, episodes_dir=tmp_path, realtime=False, image_size=IMAGE,
                             tactile_size=TACTILE, config={"sim_inference_latency_s": 0.1},
                             onnx_config={"providers": ["cpu"], "warmup_runs": 1})
    h, w2, _ = c.policy.image_shapes["top"]
    w = w2 // 2
    assert c.policy.preprocessing["top"].start_frame and w2 == 2 * c.policy.preprocessing["top"].size[0]
    seen: list[np.ndarray] = []
    predict = c.policy.predict

    def recording(state, top, tactile):
        seen.append(top.copy())
        return predict(state, top, tactile)

    c.policy.predict = recording
    runs = []
    for _ in range(2):
        first = len(seen)
        s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=120)
        runs.append((s, seen[first:]))
    c.close()
    for s, tops in runs:
        assert len(tops) >= 2 and all(t.shape == (h, w2, 3) for t in tops)
        np.testing.assert_array_equal(tops[0][:, w:], tops[0][:, :w])  # the first request is its own start
        for t in tops[1:]:
            np.testing.assert_array_equal(t[:, w:], tops[0][:, :w])
        assert any(not np.array_equal(t[:, :w], tops[0][:, :w]) for t in tops[1:])  # the current half moves
    assert not np.array_equal(runs[0][1][0][:, w:], runs[1][1][0][:, w:])  # each run its own scene and start
    # training and `vitac replay` take the episode's frame 0 as the start frame: it is the run's, up to the
    # recording's JPEG (a mean 2-3 grey levels here; the other run's start differs by about 9)
    pre = c.policy.preprocessing["top"]

    def mean_abs(a, b):
        return float(np.abs(a.astype(int) - b.astype(int)).mean())

    for k, (s, tops) in enumerate(runs):
        with Episode.open(s.path) as ep:
            recorded = pre.episode_image(lambda i: ep.image("top", i), 0)
        own, other = mean_abs(recorded[:, w:], tops[0][:, w:]), mean_abs(recorded[:, w:], runs[1 - k][1][0][:, w:])
        assert own < 4.0 and own < other / 2, (own, other)
    assert main(["replay", str(runs[0][0].path), "--model", str(model), "--every", "4", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reproduction"]["completion_abs"]["max"] < 0.05
