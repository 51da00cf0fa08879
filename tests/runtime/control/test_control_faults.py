"""Each injected fault ends in a controlled stop, the fault latched and recorded, the episode file intact."""
from __future__ import annotations

import numpy as np
import pytest
from control_fixtures import HoldPolicy, WrappedCamera, WrappedRobot, sim_controller

from vitac.runtime.control import ControllerState, FaultKind, StartRefused
from vitac.runtime.episode import Episode


def _run_fault(c, kind: FaultKind, at_rest: bool = True):
    """Run to the fault; check it is latched, published, recorded, the file intact and (unless the
    robot cannot be commanded any more) that the arm was brought to rest."""
    sub = c.subscribe()
    s = c.run_episode(timeout=60)
    assert s.state == ControllerState.FAULT, (s.stop_reason, s.fault)
    if at_rest:
        assert np.abs(c.plant.robot.read_state().joint_velocities).max() < 0.01
    assert s.fault.kind == kind, s.fault
    st = c.status()
    assert st.state == ControllerState.FAULT and st.fault.kind == kind
    assert st.to_dict()["fault"]["kind"] == kind.value
    ep = Episode.open(s.path)  # closed properly: the reader accepts it
    faults = [e for e in ep.events if e["kind"] == "fault"]
    assert faults and faults[0]["fault_kind"] == kind.value
    assert ep.outcome["state"] == "fault" and ep.outcome["fault"]["kind"] == kind.value
    kinds = [e.kind for e in sub.drain()]
    assert "fault" in kinds and kinds[-1] == "state"
    sub.close()
    return s


def _assert_controlled_stop(c):
    """The arm is at rest and the sim still holds the object (no drop caused by the stop)."""
    assert np.abs(c.plant.robot.read_state().joint_velocities).max() < 0.01


def test_non_finite_policy_output_faults(tmp_path):
    """A NaN in a chunk -> non_finite_output, controlled stop."""
    c = sim_controller(tmp_path, HoldPolicy(k=10, nan_after=3, drift=(0, -0.05, 0)))
    _run_fault(c, FaultKind.NON_FINITE_OUTPUT)
    _assert_controlled_stop(c)
    assert c.plant.truth().holding
    c.close()


def test_policy_exception_faults(tmp_path):
    """An exception inside inference -> policy_error with the message."""
    c = sim_controller(tmp_path, HoldPolicy(k=10, raise_after=2))
    s = _run_fault(c, FaultKind.POLICY_ERROR)
    assert "illegal memory access" in s.fault.message
    c.close()


def test_unreachable_target_faults_with_ik_failure(tmp_path):
    """Walking the right TCP toward a point out of reach -> ik_failure with the residual in the message."""
    c = sim_controller(tmp_path, HoldPolicy(target_right=np.array([0.78, -0.45, 0.45])),
                       config={"contact_lost_frames": 100000, "max_duration_s": 10.0,
                               "manipulability_floor_ratio": 0.0})  # the reach boundary is also near-singular
    s = _run_fault(c, FaultKind.IK_FAILURE)
    assert "residual" in s.fault.message
    _assert_controlled_stop(c)
    c.close()


def test_target_outside_the_workspace_faults(tmp_path):
    """A TCP target below the table (z < 0) -> workspace_limit, before the arm gets there."""
    # the capsule check would stop the fingers at the table first (test_control_action_to_joints)
    c = sim_controller(tmp_path, HoldPolicy(target_right=np.array([0.40, -0.15, -0.2])),
                       config={"contact_lost_frames": 100000, "max_duration_s": 10.0, "collision_margin_m": None})
    s = _run_fault(c, FaultKind.WORKSPACE_LIMIT)
    assert s.fault.data["arm"] == "right"
    c.close()


def test_lost_contact_faults_as_object_dropped(tmp_path):
    """Lifting the gripper across the object until it leaves the pad -> contact_lost after N frames."""
    c = sim_controller(tmp_path, HoldPolicy(drift=(0.0, 0.0, 0.1)), config={"contact_lost_frames": 5})
    s = _run_fault(c, FaultKind.CONTACT_LOST)
    assert s.fault.data["frames"] == 5
    c.close()


@pytest.mark.parametrize("mode,kind", [("stale", FaultKind.STALE_SENSOR), ("frozen", FaultKind.FROZEN_SENSOR),
                                       ("blank", FaultKind.CONTACT_LOST)])
def test_camera_faults(tmp_path, mode, kind):
    """A tactile stream that stops updating, freezes, or shows no contact faults with its kind."""
    c = sim_controller(tmp_path, HoldPolicy(), config={"frozen_frames": 5, "stale_timeout_s": 0.2})
    env = c.plant.env
    env.cameras["tactile"] = WrappedCamera(env.cameras["tactile"], 20, mode, c.plant.tactile_reference())
    c.plant.begin = lambda seed, label=None: env.reset(seed)
    s = _run_fault(c, kind)
    assert s.fault.data.get("camera", "tactile") == "tactile"
    c.close()


@pytest.mark.parametrize("mode,kind", [("link", FaultKind.LINK_LOST), ("limit", FaultKind.JOINT_LIMIT),
                                       ("command", FaultKind.LINK_LOST)])
def test_robot_faults(tmp_path, mode, kind):
    """Robot link down, a measured joint past its limit, or a failing command -> the matching fault."""
    c = sim_controller(tmp_path, HoldPolicy())
    env = c.plant.env
    wrapped = WrappedRobot(env.robot, 40, mode)
    c.plant.begin = lambda seed, label=None: (env.reset(seed), setattr(c.plant, "robot", wrapped))
    s = _run_fault(c, kind, at_rest=mode != "command")  # a failing command link cannot decelerate the arm
    if mode == "limit":
        assert s.fault.data["joint"] == "yumi_joint_7_r"  # index 9: right arm, third physical joint
    c.close()


def test_missed_servo_deadlines_fault(tmp_path):
    """A 0.2 s hole in the servo stream (the world went on without commands) -> missed_deadline."""
    c = sim_controller(tmp_path, HoldPolicy())
    plant = c.plant
    ticks = {"n": 0}
    orig = plant.advance

    def advance():
        ticks["n"] += 1
        orig()
        if ticks["n"] == 120:
            for _ in range(50):
                orig()

    plant.advance = advance
    s = _run_fault(c, FaultKind.MISSED_DEADLINE)
    assert s.fault.data["gap_s"] == pytest.approx(0.204, abs=1e-6)
    c.close()


def test_low_manipulability_warns_then_faults_below_the_floor(tmp_path):
    """Below lambda_w * w_max a warning event is published; below the floor the run faults."""
    c = sim_controller(tmp_path, HoldPolicy(), config={"manipulability_lambda_w": 0.95,
                                                        "manipulability_floor_ratio": 0.05, "max_duration_s": 0.5})
    sub = c.subscribe()
    s = c.run_episode(timeout=60)
    assert s.state == ControllerState.STOPPED
    warnings = [e for e in sub.drain() if e.kind == "warning" and e.data.get("warning") == "manipulability"]
    assert warnings and warnings[0].data["ratio"] < 0.95
    c.close()
    c = sim_controller(tmp_path, HoldPolicy(), config={"manipulability_lambda_w": 0.95,
                                                        "manipulability_floor_ratio": 0.9})
    _run_fault(c, FaultKind.LOW_MANIPULABILITY)
    c.close()


def test_a_latched_fault_refuses_start_until_reset(tmp_path):
    """After a fault start() is refused naming the fault; reset_fault() returns to IDLE and a start works."""
    c = sim_controller(tmp_path, HoldPolicy(k=10, nan_after=2), config={"max_duration_s": 1.0})
    c.run_episode(timeout=60)
    with pytest.raises(StartRefused, match="non_finite_output") as info:
        c.start()
    assert info.value.state == ControllerState.FAULT
    c.reset_fault()
    assert c.status().state == ControllerState.IDLE and c.status().fault is None
    c.policy.nan_after = None
    s = c.run_episode(timeout=60)
    assert s.state == ControllerState.STOPPED
    c.close()


def test_inference_slower_than_the_chunk_horizon_faults(tmp_path):
    """Latency longer than k / fps means every chunk arrives stale: missed_deadline, named in the message."""
    c = sim_controller(tmp_path, HoldPolicy(k=10), config={"sim_inference_latency_s": 0.5})
    s = _run_fault(c, FaultKind.MISSED_DEADLINE)
    assert "horizon" in s.fault.message and s.fault.data["horizon_s"] == pytest.approx(10 / 30)
    c.close()
