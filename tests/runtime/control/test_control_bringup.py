"""Bring-up motions: the pre-trace sequence, home and park; what is streamed is checked (issue 14)."""
from __future__ import annotations

import re

import numpy as np
import pytest
from control_fixtures import IMAGE, TACTILE

from vitac.runtime.control import ControllerState, TraceParams, build_sim_controller
from vitac.runtime.control.joint_move import MoveLimits, MoveRefused, plan_joint_move
from vitac.runtime.control.states import StartRefused
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.kinematics.collision import CollisionModel
from vitac.runtime.sim.robot import SimRobot


@pytest.fixture
def sent(monkeypatch):
    """Every joint command the simulated robot receives (14,) [rad], in order."""
    log: list[np.ndarray] = []
    inner = SimRobot.command_joints

    def logged(self, positions, velocities=None):
        log.append(np.array(positions, float))
        return inner(self, positions, velocities)

    monkeypatch.setattr(SimRobot, "command_joints", logged)
    return log


def _expert(tmp_path, **config):
    """A simulated-clock controller driven by the scripted expert (64 px top, 96 px tactile)."""
    return build_sim_controller("cable", policy="expert", episodes_dir=tmp_path, realtime=False, config=config,
                                image_size=IMAGE, tactile_size=TACTILE)


def _tcp_speeds(kin, qs: np.ndarray, period: float) -> np.ndarray:
    tcp = np.array([[kin.forward(q)[arm][:3, 3] for arm in ("left", "right")] for q in qs])
    return np.linalg.norm(np.diff(tcp, axis=0), axis=2).max(axis=1) / period


def test_pretrace_grasps_from_the_ready_posture_and_the_trace_follows(tmp_path, sent):
    """Sim, staged scene (robot at the ready posture, grippers open, object waiting): open -> move -> reference
    -> close -> contact all succeed; every streamed command keeps the joint limits, 0.1 m/s and the capsule
    margin; then the trace runs on that scene (no reset) and ends holding the object."""
    c = _expert(tmp_path)
    kin = c.kin
    try:
        report = c.prepare()
        assert report.ok, report.format()
        assert [s.name for s in report.steps] == ["open", "move", "reference", "close", "contact"]
        move = report.steps[1].data
        qs = np.array(sent)
        assert len(qs) >= move["ticks"] > 100  # a slow move: over 0.4 s of 4 ms ticks
        assert np.all(qs >= kin.lower) and np.all(qs <= kin.upper)
        assert _tcp_speeds(kin, qs, c.config.servo_period_s).max() <= c.config.bringup.move_max_tcp_speed_mps + 1e-9
        cm = CollisionModel(kin)
        assert min(cm.check(q).distance_m for q in qs[::5]) >= c.config.collision_margin_m
        np.testing.assert_allclose(c.plant.robot.read_state().joint_positions, c.plant.start_posture(), atol=2e-3)
        assert c.plant.env.world.holding and c.status().state == ControllerState.IDLE
        s = c.run_episode(TraceParams(), timeout=300)
        assert s.stop_reason == "completion" and s.outcome["outcome"] == "success", s.outcome
    finally:
        c.close()


def test_start_with_pretrace_refuses_when_the_grasp_finds_no_contact(tmp_path, monkeypatch):
    """A start posture 3 cm above the object: every motion succeeds, the contact check does not, and the trace
    is refused naming the step; nothing is recorded."""
    c = _expert(tmp_path)
    try:
        real = type(c.plant).start_posture

        def above(plant):
            q = real(plant)
            right = c.kin.forward(q)["right"].copy()
            right[2, 3] += 0.03
            res = c.kin.solve_ik({"left": c.kin.forward(q)["left"], "right": right}, q)
            return res.q

        monkeypatch.setattr(type(c.plant), "start_posture", above)
        with pytest.raises(StartRefused, match="pre-trace failed at contact"):
            c.start(TraceParams(pretrace=True))
        assert c.last_bringup.steps[-1].name == "contact" and not c.last_bringup.ok
        assert all(s.ok for s in c.last_bringup.steps[:-1])
        assert not list(tmp_path.glob("*.hdf5*")) and c.status().state == ControllerState.IDLE
    finally:
        c.close()


def test_home_and_park_move_to_the_configured_postures_and_refuse_a_colliding_one(tmp_path):
    """home = the ready posture (default), park = a configured one; a park posture that puts the left gripper
    into the body is refused before anything moves, naming the pair."""
    kin = YumiKinematics()
    park = kin.ready_posture()
    park[0] += 0.3
    c = _expert(tmp_path, bringup={"park_joints_rad": park.tolist()})
    try:
        home = c.move("home")
        assert home.ok, home.format()
        np.testing.assert_allclose(c.plant.robot.read_state().joint_positions, kin.ready_posture(), atol=2e-3)
        assert c.move("park").ok
        np.testing.assert_allclose(c.plant.robot.read_state().joint_positions, park, atol=2e-3)

        bad = kin.ready_posture()
        bad[2] += 1.2  # left gripper into the body
        c.config.bringup.park_joints_rad = tuple(bad.tolist())
        before = c.plant.robot.read_state().joint_positions.copy()
        refused = c.move("park")
        assert not refused.ok and re.search(r"left_(gripper|fingers) and body are", refused.steps[0].detail)
        assert refused.steps[0].data["check"] == "collision"
        np.testing.assert_allclose(c.plant.robot.read_state().joint_positions, before, atol=1e-9)
    finally:
        c.close()


def test_a_move_whose_arm_does_not_follow_brakes_to_rest(tmp_path, sent, monkeypatch):
    """The measured joints stay where they were (a blocked arm): the move stops within the tolerance and
    the last commands decelerate to rest instead of jumping."""
    c = _expert(tmp_path)
    try:
        frozen = c.plant.robot.read_state()
        monkeypatch.setattr(SimRobot, "read_state", lambda self: frozen)
        report = c.move("home")
        step = report.steps[0]
        assert not report.ok and "does not follow" in step.detail and "braked" in step.detail
        qs = np.array(sent)
        assert len(qs) < step.data["ticks"]  # it did not run the whole plan
        steps = np.abs(np.diff(qs, axis=0)).max(axis=1)
        assert steps[-1] < 1e-3 and steps[-1] < steps.max()  # slowing to rest at the end
    finally:
        c.close()


def test_plan_time_scales_to_the_tcp_cap_and_checks_every_tick():
    """A fast joint limit would exceed 0.1 m/s at the TCP: the plan is slowed until every tick keeps it."""
    kin = YumiKinematics()
    q0 = kin.ready_posture()
    q1 = q0.copy()
    q1[8] += 0.4
    limits = MoveLimits(kin.velocity_limit, 20.0, 200.0, kin.lower, kin.upper, 0.1, 0.005, 0.004)
    plan = plan_joint_move(kin, q0, q1, limits, CollisionModel(kin))
    assert plan.time_scale < 1.0 and plan.max_tcp_speed_mps <= 0.1 + 1e-9
    assert _tcp_speeds(kin, plan.positions, 0.004).max() <= 0.1 + 1e-9
    np.testing.assert_allclose(plan.positions[0], q0) and np.testing.assert_allclose(plan.positions[-1], q1)
    outside = q0.copy()
    outside[0] = kin.upper[0] + 0.1
    with pytest.raises(MoveRefused, match="outside"):
        plan_joint_move(kin, q0, outside, limits)
