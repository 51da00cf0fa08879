"""The whole tracing loop on the simulator: closed-loop success, stops, refusals, events, recording."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from control_fixtures import IMAGE, TACTILE, HoldPolicy, sim_controller

from vitac.runtime.control import ControllerState, StartRefused, TraceParams, build_sim_controller
from vitac.runtime.episode import Episode


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scripted_expert_traces_the_cable_to_success_closed_loop(tmp_path, seed):
    """The scripted expert behind the Policy interface, closed loop in simulated time, ends in success."""
    c = build_sim_controller("cable", policy="expert", episodes_dir=tmp_path, seed=seed, realtime=False,
                             image_size=IMAGE, tactile_size=TACTILE)
    s = c.run_episode(timeout=120)
    assert s.state == ControllerState.COMPLETED and s.stop_reason == "completion"
    assert s.outcome["outcome"] == "success", s.outcome
    assert s.outcome["completion_ratio"] >= 0.95
    ep = Episode.open(s.path)
    assert len(ep) == s.steps + 1  # every step, plus the step that met the stop rule
    assert ep.outcome["outcome"] == "success" and ep.meta.sim
    assert "completion" in {e["kind"] for e in ep.events}
    assert np.all(np.isfinite(ep.action_joint[:-1]))
    c.close()


def test_completion_rule_stops_after_n_consecutive_steps(tmp_path):
    """A policy predicting completion 1.0 from the start stops after exactly completion_steps steps."""
    c = sim_controller(tmp_path, HoldPolicy(completion=1.0), config={"completion_steps": 4})
    s = c.run_episode(timeout=60)
    assert s.state == ControllerState.COMPLETED and s.steps == 3  # the 4th high step stops before acting
    c.close()


def test_completion_below_threshold_never_stops_and_max_duration_does(tmp_path):
    """Completion just under the threshold never stops the run; the maximum duration does (STOPPED)."""
    c = sim_controller(tmp_path, HoldPolicy(completion=0.98), config={"completion_threshold": 0.985})
    s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=60)
    assert s.state == ControllerState.STOPPED and s.stop_reason == "max_duration"
    assert s.steps == 30
    c.close()


def test_trace_params_override_the_threshold(tmp_path):
    """TraceParams.completion_threshold replaces the config's for that run."""
    c = sim_controller(tmp_path, HoldPolicy(completion=0.5))
    s = c.run_episode(TraceParams(completion_threshold=0.4, max_duration_s=2.0), timeout=60)
    assert s.state == ControllerState.COMPLETED
    c.close()


def test_latency_compensation_in_the_loop_skips_stale_actions_and_never_starves(tmp_path):
    """With 0.5 s modelled inference latency, chunk hand-overs skip >= 15 actions and no step waits."""
    c = sim_controller(tmp_path, HoldPolicy(k=60, drift=(0.0, -0.03, 0.0)),
                       config={"sim_inference_latency_s": 0.5, "max_duration_s": 6.0})
    s = c.run_episode(timeout=60)
    ep = Episode.open(s.path)
    chunk_events = [e for e in ep.events if e["kind"] == "chunk" and e.get("step", 0) > 0]
    assert len(chunk_events) >= 2
    assert all(e["skipped"] >= 15 for e in chunk_events)
    assert s.timing["starved_steps"] == 0 and s.timing["late_handovers"] == 0
    assert s.timing["e2e_ms_median"] >= 500.0
    c.close()


def test_sync_mode_stalls_the_servo_stream_at_every_chunk_boundary(tmp_path):
    """Sync mode (the comparison): one servo gap of about one inference per chunk, actions from index 0."""
    c = sim_controller(tmp_path, HoldPolicy(k=20), config={"inference_mode": "sync", "sim_inference_latency_s": 0.4,
                                                           "max_duration_s": 3.0})
    s = c.run_episode(timeout=60)
    assert s.state == ControllerState.STOPPED
    assert s.timing["max_servo_gap_ms"] >= 400.0
    assert s.timing["missed_deadlines"] >= 3
    assert _pred(s.path, "chunk_index")[:20].astype(int).tolist() == list(range(20))
    assert _pred(s.path, "skipped").max() == 0.0
    c.close()


def _pred(path, key):
    import h5py

    with h5py.File(path, "r") as f:
        return f[f"predictions/{key}"][()]


def test_stop_is_controlled_idempotent_and_holds_the_grasp(tmp_path):
    """stop() mid-run decelerates to rest (velocities ~0), the state is STOPPED, a second stop is a no-op."""
    c = sim_controller(tmp_path, HoldPolicy(drift=(0.0, -0.08, 0.0)), config={"max_duration_s": 30.0})
    sub = c.subscribe()
    c.start()
    while True:
        e = sub.get(timeout=30)
        assert e is not None
        if e.kind == "chunk" and e.data.get("serial", 0) >= 2:
            break
    c.stop()
    c.stop()
    s = c.wait(60)
    assert s.state == ControllerState.STOPPED and s.stop_reason == "stop"
    state = c.plant.robot.read_state()
    assert np.abs(state.joint_velocities).max() < 0.01
    assert c.plant.truth().holding
    c.stop()
    assert c.status().state == ControllerState.STOPPED
    sub.close()
    c.close()


def test_a_start_that_cannot_anchor_at_the_measured_state_is_refused_and_records_nothing(tmp_path):
    """A robot without fresh feedback at start (EgmRobot.reanchor raises LinkError) -> StartRefused
    naming the cause, state unchanged, no episode file, and a later start works."""
    from vitac.runtime.robots.egm import LinkError

    c = sim_controller(tmp_path, HoldPolicy(), config={"max_duration_s": 0.3})
    begin = c.plant.begin

    def stale(seed, label=None):
        raise LinkError("EGM right arm: no feedback within feedback_timeout_s (0.05 s)")

    c.plant.begin = stale
    with pytest.raises(StartRefused, match="measured robot state.*right arm") as info:
        c.start()
    assert info.value.state == ControllerState.IDLE and not list(tmp_path.glob("*.hdf5*"))
    c.plant.begin = begin
    assert c.run_episode(timeout=60).state == ControllerState.STOPPED
    c.close()


def test_start_refuses_without_a_model_and_while_running(tmp_path):
    """No model -> StartRefused('no model'); a second start while running -> 'already running'."""
    c = sim_controller(tmp_path, None)
    with pytest.raises(StartRefused, match="no model") as info:
        c.start()
    assert info.value.state == ControllerState.IDLE and "no model" in info.value.reason
    c.close()
    c = sim_controller(tmp_path, HoldPolicy(), config={"max_duration_s": 5.0})
    gate = threading.Event()
    orig = c.policy.predict

    def slow(*a):
        gate.wait(10)
        return orig(*a)

    c.policy.predict = slow
    c.start()
    with pytest.raises(StartRefused, match="already running"):
        c.start()
    gate.set()
    c.stop()
    c.wait(30)
    c.close()


def test_start_refuses_without_tactile_contact(tmp_path):
    """A tactile image without contact refuses the start with the reason."""
    c = sim_controller(tmp_path, HoldPolicy())
    blank = c.plant.tactile_reference()
    from control_fixtures import WrappedCamera

    env = c.plant.env
    env.cameras["tactile"] = WrappedCamera(env.cameras["tactile"], 0, "blank", blank)
    c.plant.begin = lambda seed, label=None: None  # keep the wrapped camera
    with pytest.raises(StartRefused, match="no tactile contact"):
        c.start()
    c.close()


def test_events_fan_out_to_every_subscriber(tmp_path):
    """Two subscribers both receive the run's state, chunk and episode events, in order."""
    c = sim_controller(tmp_path, HoldPolicy(completion=1.0))
    a, b = c.subscribe(), c.subscribe()
    s = c.run_episode(timeout=60)
    ka, kb = [e.kind for e in a.drain()], [e.kind for e in b.drain()]
    assert ka == kb
    assert ka[0] == "state" and "chunk" in ka and "completion" in ka and "episode" in ka
    assert s.state == ControllerState.COMPLETED
    a.close()
    b.close()
    c.close()


def test_status_is_json_friendly_with_every_contract_field(tmp_path):
    """status().to_dict() has the contract's fields and json.dumps accepts it."""
    import json

    c = sim_controller(tmp_path, HoldPolicy(), config={"max_duration_s": 0.5})
    assert c.status().to_dict()["state"] == "idle"
    c.run_episode(timeout=60)
    d = c.status().to_dict()
    json.dumps(d)
    for key in ("state", "episode_id", "step", "time_s", "completion", "contact", "tcp_speed_mps", "manipulability",
                "rates", "latencies", "fault"):
        assert key in d
    assert set(d["contact"]) == {"present", "u", "v", "offset_px"}
    assert set(d["rates"]) == {"policy_hz", "servo_hz"} and set(d["latencies"]) == {"inference_ms", "e2e_ms"}
    assert d["contact"]["present"] is True
    views = c.latest_views()
    assert views["top"].shape == (IMAGE, IMAGE, 3) and views["tactile"].dtype == np.uint8
    c.close()


def test_realtime_mode_runs_a_short_trace_and_records_it(tmp_path):
    """Real-time threads (servo, steps, inference) run a 1 s trace to a controlled stop with an intact file."""
    # The machine running the tests may be loaded: deadline faults are off so the test does not depend on timing.
    c = build_sim_controller("cable", policy="expert", episodes_dir=tmp_path, realtime=True, image_size=IMAGE,
                             tactile_size=TACTILE, config={"deadline_fault": False})
    s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=60)
    assert s.state in (ControllerState.STOPPED, ControllerState.COMPLETED)
    ep = Episode.open(s.path)
    assert len(ep) >= 5 and ep.outcome is not None
    assert s.timing["servo_ticks"] > 100
    c.close()


def test_hold_arm_option_keeps_the_holding_arm_still(tmp_path):
    """With hold_arm='left' the left joints stay at their start even when the policy moves that arm."""

    class MoveLeft(HoldPolicy):
        def predict(self, state, top, tactile):
            out = super().predict(state, top, tactile)
            out.actions[:, 0] += 0.02
            return out

    c = sim_controller(tmp_path, MoveLeft(), config={"hold_arm": "left", "max_duration_s": 1.0})
    q0 = c.plant.robot.read_state().joint_positions.copy()
    s = c.run_episode(timeout=60)
    q1 = c.plant.robot.read_state().joint_positions
    assert s.state == ControllerState.STOPPED
    np.testing.assert_allclose(q1[:7], q0[:7], atol=1e-6)
    c.close()


def test_speed_clamp_keeps_the_commanded_tcp_under_the_limit(tmp_path):
    """A policy asking for 2 m/s gets commands whose TCP moves <= 0.4 m/s between policy steps."""
    c = sim_controller(tmp_path, HoldPolicy(drift=(0.0, -2.0, 0.0)),
                       config={"max_duration_s": 0.6, "contact_lost_frames": 1000})
    s = c.run_episode(timeout=60)
    ep = Episode.open(s.path)
    cmd = ep.action_cartesian[:, 7:10]
    ok = np.all(np.isfinite(cmd), axis=1)
    steps = np.linalg.norm(np.diff(cmd[ok], axis=0), axis=1) * 30.0
    assert steps.max() <= 0.4 + 1e-6 and steps.max() > 0.39
    assert _pred(s.path, "speed_clamped")[ok].max() == 1.0
    c.close()


def test_a_whole_sim_trace_runs_where_torch_cannot_be_imported(torch_free, tmp_path):
    """DESIGN.md's promise: controller + simulator + recording need no torch (nor train/export/server)."""
    proc = torch_free(f"""
        from vitac.runtime.control import build_sim_controller
        c = build_sim_controller("cable", policy="expert", episodes_dir={str(tmp_path)!r}, realtime=False,
                                 image_size=64, seed=1)
        s = c.run_episode(timeout=120)
        c.close()
        print("OUTCOME", s.state.value, s.outcome["outcome"])
    """)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "OUTCOME completed success" in proc.stdout


def test_realtime_mode_with_the_servo_process_records_and_stops(tmp_path):
    """servo_process: the child streams, the plant thread feeds the simulator; a controlled stop, an intact file."""
    c = build_sim_controller("cable", policy="expert", episodes_dir=tmp_path, realtime=True, image_size=IMAGE,
                             tactile_size=TACTILE, config={"deadline_fault": False, "servo_process": True,
                                                           "servo_priority": None})
    assert c.uses_servo_process
    s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=60)
    assert s.state in (ControllerState.STOPPED, ControllerState.COMPLETED)
    assert Episode.open(s.path).outcome is not None and s.timing["servo_ticks"] > 100
    assert 3.0 < s.timing["servo_period_p50_ms"] < 5.0
    assert s.timing["servo_process"]["lost_rows"] == 0 and s.timing["servo_process"]["sched_fifo"] is False
    # the process is kept for the next run
    pid = c._servo.info["pid"]
    s2 = c.run_episode(TraceParams(max_duration_s=0.5), timeout=60)
    assert s2.state in (ControllerState.STOPPED, ControllerState.COMPLETED) and c._servo.info["pid"] == pid
    c.close()
    assert c._servo is None


def test_servo_process_death_is_a_link_fault(tmp_path):
    """Killing the servo process mid-run ends the run in a LINK_LOST fault with the episode closed."""
    import os
    import signal
    import threading

    from vitac.runtime.control.states import FaultKind

    c = build_sim_controller("cable", policy="expert", episodes_dir=tmp_path, realtime=True, image_size=IMAGE,
                             tactile_size=TACTILE, config={"deadline_fault": False, "servo_process": True,
                                                           "servo_priority": None})
    c.start(TraceParams(max_duration_s=10.0))
    threading.Timer(1.0, lambda: os.kill(c._servo.info["pid"], signal.SIGKILL)).start()
    s = c.wait(timeout=30)
    assert s.state == ControllerState.FAULT and s.fault.kind == FaultKind.LINK_LOST
    assert "servo process" in s.fault.message
    assert Episode.open(s.path).outcome["state"] == "fault"
    c.close()
