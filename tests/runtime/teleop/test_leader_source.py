"""Teleoperation through the tracing loop: engage, ramp-in, deadman, haptics, recording (simulator)."""
from __future__ import annotations

import dataclasses
import re
import time

import numpy as np
import pytest

from vitac.runtime.control import ControllerState, TraceParams, build_sim_controller
from vitac.runtime.control.states import FaultKind
from vitac.runtime.sim.robot import SimRobot
from vitac.runtime.teleop.haptic_alerts import HapticAlerts
from vitac.runtime.teleop.leader import Feedback, LeaderState
from vitac.runtime.teleop.leader_source import LeaderSource
from vitac.runtime.teleop.recording import RecordingConfig, RecordingSession
from vitac.runtime.teleop.sim_leader import SimLeader
from vitac.runtime.teleop.teleop_config import TeleopConfig


def _controller(tmp_path, **config):
    return build_sim_controller("cable", episodes_dir=tmp_path, realtime=False, config=config, image_size=64,
                                tactile_size=96)


def _run_until(controller, leader, timeout_s: float = 120.0):
    deadline = time.monotonic() + timeout_s
    while controller.status().state == ControllerState.RUNNING and not getattr(leader, "finished", False):
        assert time.monotonic() < deadline, "the run did not end"
        time.sleep(0.01)
    controller.stop()
    return controller.wait(30)


def test_the_simulated_operator_traces_through_the_leader_and_the_episode_says_so(tmp_path):
    """Leader -> FK -> the loop: the operator's trace succeeds; the file is a teleoperation episode whose
    /action_raw/joint are the leader's joints and whose action is their forward kinematics."""
    c = _controller(tmp_path)
    try:
        leader = SimLeader(c.plant, seed=1)
        leader.connect()
        src = LeaderSource(leader, c.kin)
        c.start(TraceParams(operator="ada"), source=src)
        s = _run_until(c, leader)
        assert s.outcome["outcome"] == "success", s.outcome
        from vitac.runtime.episode import Episode

        with Episode.open(s.path) as ep:
            assert ep.meta.extra["source"] == "teleoperation" and ep.meta.extra["operator"] == "ada"
            assert ep.meta.extra["action_source"] == "leader:sim"
            q = ep.action_joint[-1, :14]
            np.testing.assert_allclose(ep.action[-1, 7:10], c.kin.ee_pose(q)[7:10], atol=1e-9)
    finally:
        c.close()


def test_a_misaligned_leader_never_engages_and_faults_naming_the_joint(tmp_path):
    """0.8 rad off on the right arm's first joint (engage within 0.5): the follower never moves; after the
    timeout the run faults ``leader`` naming the joint; a warning said so while waiting."""
    c = _controller(tmp_path)
    try:
        leader = SimLeader(c.plant, misalignment_rad=0.8, tremor_rad=0.0)
        leader.connect()
        src = LeaderSource(leader, c.kin, TeleopConfig(engage_timeout_s=1.0))
        sub = c.subscribe()
        q0 = c.plant.robot.read_state().joint_positions.copy()
        c.start(TraceParams(), source=src)
        s = c.wait(60)
        assert s.fault is not None and s.fault.kind == FaultKind.LEADER
        assert re.search(r"right joint 0 differs by 0\.[78]\d rad", s.fault.message), s.fault.message
        np.testing.assert_allclose(c.plant.robot.read_state().joint_positions, q0, atol=1e-6)
        kinds = []
        while (ev := sub.get(timeout=0.1)) is not None:
            kinds.append(ev.data.get("warning"))
        assert "leader_misaligned" in kinds
    finally:
        c.close()


def test_ramp_in_moves_to_a_slightly_misaligned_leader_without_a_jump(tmp_path, monkeypatch):
    """A still leader 0.3 rad off on the right arm's first joint (within the threshold): the follower moves to
    the leader's pose over the ramp, and no streamed command moves a TCP faster than the 0.4 m/s cap.
    (Contact monitoring is off: the follower leaves the object on purpose.)"""
    sent = []
    inner = SimRobot.command_joints
    monkeypatch.setattr(SimRobot, "command_joints", lambda self, p, v=None: (sent.append(np.array(p)), inner(self, p, v))[1])
    c = _controller(tmp_path, contact_lost_frames=100_000)
    try:
        q0 = c.plant.robot.read_state().joint_positions.copy()
        leader = SimLeader(c.plant, misalignment_rad=-0.3, tremor_rad=0.0, drill=lambda t: q0)  # away from the left arm
        leader.connect()
        src = LeaderSource(leader, c.kin, TeleopConfig(ramp_s=1.0))
        c.start(TraceParams(max_duration_s=3.0), source=src)
        c.wait(60)
        qs = np.array(sent)
        tcp = np.array([c.kin.forward(q)["right"][:3, 3] for q in qs])
        speed = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / c.config.servo_period_s
        assert speed.max() <= c.config.max_tcp_speed_mps + 1e-6
        goal = c.kin.forward(leader.read().joints)["right"][:3, 3]
        assert np.linalg.norm(tcp[0] - goal) > 0.02  # it started well away from the leader's pose ...
        assert np.linalg.norm(tcp[-1] - goal) < 0.005  # ... and ended there
    finally:
        c.close()


@dataclasses.dataclass
class _Deadman:
    """Wraps a leader; the deadman is released between ``off`` and ``on`` (sim time [s])."""

    inner: SimLeader
    off: float
    on: float
    name: str = "sim"
    kind: str = "joint"
    port: str = "sim"

    def connect(self):
        self.inner.connect()

    def start_episode(self):
        self.inner.start_episode()

    def align(self, follower_q):
        self.inner.align(follower_q)

    def read(self) -> LeaderState:
        s = self.inner.read()
        return dataclasses.replace(s, deadman=not (self.off <= s.timestamp < self.on))

    def send_feedback(self, feedback):
        pass

    def disconnect(self):
        self.inner.disconnect()


def test_deadman_release_holds_the_follower_and_a_press_ramps_in_again(tmp_path):
    c = _controller(tmp_path)
    try:
        leader = _Deadman(SimLeader(c.plant, seed=2), off=1.0, on=2.0)
        leader.connect()
        src = LeaderSource(leader, c.kin, TeleopConfig(ramp_s=0.5))
        sub = c.subscribe()
        c.start(TraceParams(max_duration_s=3.0), source=src)
        s = c.wait(60)
        assert s.fault is None and src.disengagements == 1
        messages = []
        while (ev := sub.get(timeout=0.1)) is not None:
            messages.append(str(ev.data.get("message", "")))
        assert any("deadman released" in m for m in messages)
        assert sum("leader engaged" in m for m in messages) == 2
        from vitac.runtime.episode import Episode

        with Episode.open(s.path) as ep:
            t, tcp = ep.timestamps, ep.ee_pose[:, 7:10]
            held = (t > 1.3) & (t < 1.95)  # after braking, before the press
            assert np.ptp(tcp[held], axis=0).max() < 1e-3
            assert np.ptp(tcp[t > 2.2], axis=0).max() > 2e-3  # following again
    finally:
        c.close()


def test_haptic_alert_rule_has_hysteresis_hold_times_and_grows_towards_the_singularity():
    cfg = TeleopConfig(manipulability_lambda_w=0.2, hysteresis=0.02, min_on_s=0.25, min_off_s=0.25,
                       intensity_at_threshold=0.4)
    alerts = HapticAlerts(cfg, pad_half_height_px=40.0, pad_centre_px=(48.0, 48.0))
    ok = {"left": 0.6, "right": 0.6}
    centred = (48.0, 48.0)
    assert alerts.update(0.0, ok, centred).pattern == {"left": "off", "right": "off"}
    f = alerts.update(0.5, {"left": 0.19, "right": 0.6}, centred)
    assert f.pattern["left"] == "steady" and f.intensity["left"] == pytest.approx(0.4 + 0.6 * 0.05)
    # back above the threshold but inside the hysteresis band: still on; above it but too soon: still on
    assert alerts.update(0.6, {"left": 0.21, "right": 0.6}, centred).pattern["left"] == "steady"
    assert alerts.update(0.6, {"left": 0.3, "right": 0.6}, centred).pattern["left"] == "steady"
    assert alerts.update(0.8, {"left": 0.3, "right": 0.6}, centred).pattern["left"] == "off"
    # deeper means stronger, and a quick re-entry waits for the minimum off time
    assert alerts.update(0.9, {"left": 0.02, "right": 0.6}, centred).pattern["left"] == "off"
    assert alerts.update(1.1, {"left": 0.02, "right": 0.6}, centred).intensity["left"] == pytest.approx(0.94)
    # tactile cues on the sliding arm: near the edge, then lost
    assert alerts.update(2.0, ok, (48.0, 48.0 + 35.0)).pattern["right"] == "double"
    assert alerts.update(2.1, ok, None).pattern["right"] == "pulse"
    assert alerts.alerts_raised == {"left": 2, "right": 0}
    with pytest.raises(Exception, match="feedback.intensity.left"):
        Feedback({"left": 1.5, "right": 0.0}, {"left": "steady", "right": "off"})


def test_driving_an_arm_towards_a_singular_pose_fires_the_alert_on_that_arm(tmp_path):
    """The simulated operator swings the right arm out and stretches its elbow (w / w_max from 0.87 to 0.14):
    the right motor of the serial vibration board (the fake microcontroller on a pseudo-terminal) turns on,
    the left one never does."""
    import threading

    from vitac.runtime.teleop.fake_haptics_mcu import FakeHapticsMcu
    from vitac.runtime.teleop.serial_haptics import SerialHaptics, SerialHapticsConfig

    c = _controller(tmp_path, manipulability_floor_ratio=0.01, contact_lost_frames=100_000)
    with FakeHapticsMcu() as mcu:
        seen, stop = set(), threading.Event()

        def watch():
            while not stop.is_set():
                left, right = mcu.motors_on()
                seen.update({"left"} if left else set(), {"right"} if right else set())
                time.sleep(0.001)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            q0 = c.plant.robot.read_state().joint_positions.copy()
            q_sing = q0.copy()
            q_sing[7 + 0] -= 0.8  # right axis 1: away from the left arm
            q_sing[7 + 3] = 1.34  # right axis 3 (the elbow) near straight
            q_sing[7 + 5] = 0.6  # right axis 5
            leader = SimLeader(c.plant, tremor_rad=0.0,
                               drill=lambda t: q0 + min(t / 4.0, 1.0) * (q_sing - q0))
            leader.connect()
            device = SerialHaptics(SerialHapticsConfig(port=mcu.path))
            device.connect()
            src = LeaderSource(leader, c.kin, alerts=HapticAlerts(), device=device)
            c.start(TraceParams(max_duration_s=5.0), source=src)
            c.wait(60)
            time.sleep(0.05)
            device.close()
        finally:
            stop.set()
            c.close()
    patterns = [fb.pattern for _, fb in src.feedback_log]
    assert any(p["right"] == "steady" for p in patterns) and all(p["left"] == "off" for p in patterns)
    assert src.alerts.alerts_raised["right"] >= 1
    assert seen == {"right"}


def test_recording_session_keeps_good_episodes_and_discards_leave_no_file(tmp_path):
    """Two episodes with the pre-trace grasp: one saved (labelled), one discarded (its file gone); a save
    of a failed gate is refused with the reasons."""
    c = _controller(tmp_path)
    try:
        leader = SimLeader(c.plant, seed=3)
        leader.connect()
        session = RecordingSession(c, LeaderSource(leader, c.kin),
                                   RecordingConfig(object="cable", operator="ada", episodes=1, max_duration_s=2.0,
                                                   min_duration_s=3.0))
        session.start_episode()
        _run_until(c, leader)
        gate = session.stop_episode()
        assert not gate.ok and "too short" in gate.reasons[0]
        with pytest.raises(Exception, match="health gate failed"):
            session.save()
        doomed = session.pending
        session.discard()
        assert not doomed.exists() and not list(tmp_path.glob("*.partial"))
        session.config.min_duration_s = 1.0
        session.start_episode()
        _run_until(c, leader)
        assert session.stop_episode().ok
        kept = session.save()
        assert session.state == "done" and kept.exists()
        from vitac.runtime.episode import Episode

        with Episode.open(kept) as ep:
            assert ep.labels is not None and ep.meta.extra["source"] == "teleoperation"
        assert sorted(p.name for p in tmp_path.glob("*.hdf5")) == [kept.name]
    finally:
        c.close()


def test_the_terminal_drives_start_stop_discard_and_save(tmp_path):
    """``vitac record --robot``'s terminal loop on the simulator: Enter starts, Enter (once the operator is done)
    stops, ``d`` discards, then a second episode is saved and the session is done."""
    from vitac.runtime.teleop.robot_recording import drive_session

    c = _controller(tmp_path)
    try:
        leader = SimLeader(c.plant, seed=4)
        leader.connect()
        session = RecordingSession(c, LeaderSource(leader, c.kin),
                                   RecordingConfig(object="cable", episodes=1, max_duration_s=3.0))
        answers = iter(["", "STOP", "d", "", "STOP", "s"])
        said = []

        def ask(prompt: str) -> str:
            said.append(prompt)
            answer = next(answers)
            if answer == "STOP":
                _run_until_done = time.monotonic() + 60
                while c.status().state == ControllerState.RUNNING and not leader.finished:
                    assert time.monotonic() < _run_until_done
                    time.sleep(0.01)
                return ""
            return answer

        drive_session(session, ask=ask, say=said.append)
        assert session.state == "done" and session.discarded == 1 and len(session.saved) == 1
        assert any("discarded" in line for line in said) and any(line.startswith("  saved") for line in said)
        assert [p.name for p in tmp_path.glob("*.hdf5")] == [session.saved[0].name]
    finally:
        c.close()
