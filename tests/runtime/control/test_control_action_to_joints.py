"""Action -> joints: IK to the (clamped) pose, feed-forward equals the chunk's twist, hold arm, refusals."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.control.action_to_joints import ActionToJoints
from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.control.states import ControllerFault, FaultKind
from vitac.runtime.errors import ConfigError
from vitac.runtime.kinematics import YumiKinematics

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def kin():
    return YumiKinematics()


def _mapper(kin, **cfg):
    m = ActionToJoints(kin, "cartesian", DT, ControllerConfig(**cfg))
    q0 = kin.ready_posture()
    m.reset(q0, np.zeros(2))
    return m, q0


def _action(kin, q, grip=(0.0, 0.0)):
    return np.concatenate([kin.ee_pose(q), grip])


def test_a_reachable_small_step_is_solved_to_its_pose(kin):
    """A 5 mm step of the right TCP: IK puts the TCP there within tolerance, joints within limits."""
    m, q0 = _mapper(kin)
    a = _action(kin, q0)
    a[7:10] += [0.0, -0.005, 0.0]
    t = m.map(a)
    np.testing.assert_allclose(kin.ee_pose(t.q)[7:10], a[7:10], atol=1e-3)
    assert np.all(t.q >= kin.lower) and np.all(t.q <= kin.upper)
    assert not t.clamped


def test_feed_forward_maps_the_chunks_next_step_to_joint_velocity(kin):
    """J(q) dq reproduces the Cartesian velocity from this action to the next one."""
    m, q0 = _mapper(kin)
    a = _action(kin, q0)
    nxt = a.copy()
    nxt[7:10] += np.array([0.0, -0.1, 0.0]) * DT  # 0.1 m/s along -y
    t = m.map(a, nxt)
    v = kin.jacobian(t.q, "right") @ t.velocity[7:14]
    np.testing.assert_allclose(v[:3], [0.0, -0.1, 0.0], atol=2e-3)
    np.testing.assert_allclose(v[3:], 0.0, atol=2e-2)
    assert np.abs(t.velocity[:7]).max() < 1e-9  # the left arm's poses do not change


def test_hold_arm_keeps_its_start_joints_whatever_the_action(kin):
    """With hold_arm='left', the left 7 joints of the target equal the start posture."""
    m, q0 = _mapper(kin, hold_arm="left")
    a = _action(kin, q0)
    a[0:3] += 0.01
    t = m.map(a)
    np.testing.assert_allclose(t.q[:7], q0[:7])


def test_non_finite_and_zero_quaternion_actions_fault(kin):
    """NaN elements or a zero quaternion raise ControllerFault(non_finite_output) naming the element."""
    m, q0 = _mapper(kin)
    a = _action(kin, q0)
    a[9] = np.nan
    with pytest.raises(ControllerFault) as info:
        m.map(a)
    assert info.value.fault.kind == FaultKind.NON_FINITE_OUTPUT and info.value.fault.data["indices"] == [9]
    a = _action(kin, q0)
    a[10:14] = 0.0
    with pytest.raises(ControllerFault, match="zero norm"):
        m.map(a)


def test_joint_space_actions_are_clipped_and_speed_limited(kin):
    """Joint-space: a target past a limit is clipped; a large jump is scaled to the TCP speed limit."""
    m = ActionToJoints(kin, "joint", DT, ControllerConfig())
    q0 = kin.ready_posture()
    m.reset(q0, np.zeros(2))
    a = np.concatenate([q0 + 0.3, [0.0, 0.0]])
    t = m.map(a)
    step = np.linalg.norm(kin.ee_pose(t.q)[7:10] - kin.ee_pose(q0)[7:10]) / DT
    assert t.clamped and step <= 0.4 + 1e-6


def test_config_refuses_an_empty_workspace_and_a_floor_above_the_alert():
    """ControllerConfig validation: workspace_min_m < workspace_max_m, floor < lambda_w (ConfigError via build_config)."""
    from vitac.runtime.config import build_config

    with pytest.raises(ConfigError, match="workspace"):
        build_config(ControllerConfig, {"workspace_min_m": [0.5, 0, 0], "workspace_max_m": [0.4, 1, 1]})
    with pytest.raises(ConfigError, match="manipulability_floor_ratio"):
        build_config(ControllerConfig, {"manipulability_floor_ratio": 0.3})
    with pytest.raises(ConfigError, match="servo_rate_hz"):
        build_config(ControllerConfig, {"servo_rate_hz": -1})


def test_separation_guard_keeps_the_tcps_apart(kin):
    """Targets that would bring the TCPs within min_tcp_separation_m stop at that distance."""
    m, q0 = _mapper(kin, hold_arm="left", min_tcp_separation_m=0.05, collision_margin_m=None)
    a = _action(kin, q0)
    a[7:10] = a[0:3] + np.array([0.0, -0.02, 0.0])  # 20 mm from the holding TCP
    for _ in range(20):  # the speed clamp approaches it 13 mm per step
        t = m.map(a)
        gap = np.linalg.norm(t.ee_pose[7:10] - t.ee_pose[0:3])
        assert gap >= 0.05 - 1e-9
    np.testing.assert_allclose(gap, 0.05, atol=1e-6)
    assert m.separation_clamps > 0
    off, _ = _mapper(kin, hold_arm="left", min_tcp_separation_m=None, collision_margin_m=None)
    for _ in range(20):
        t = off.map(a)
    assert np.linalg.norm(t.ee_pose[7:10] - t.ee_pose[0:3]) < 0.03


def test_collision_check_faults_an_arm_driven_into_the_other_naming_the_pair(kin):
    """Without the TCP guard, the capsule check stops the sliding arm before its gripper meets the holding arm."""
    m, q0 = _mapper(kin, hold_arm="left", min_tcp_separation_m=None)
    a = _action(kin, q0)
    a[7:10] = a[0:3] + np.array([0.0, -0.02, 0.0])  # 20 mm from the holding TCP
    with pytest.raises(ControllerFault) as e:
        for _ in range(20):
            t = m.map(a)
            assert np.linalg.norm(t.ee_pose[7:10] - t.ee_pose[0:3]) > 0.04    # stopped (the grippers touch at 45 mm)
    f = e.value.fault
    assert f.kind is FaultKind.COLLISION
    assert f.data["pair"][0].startswith("left_") and f.data["pair"][1].startswith("right_")
    assert f.data["distance_m"] < f.data["margin_m"] == 0.005
    assert m.min_clearance is not None and m.min_clearance.distance_m == f.data["distance_m"]


def test_collision_check_faults_fingers_into_the_table_inside_the_workspace_box(kin):
    """A TCP target 10 mm above the table is inside the workspace box, but the fingertips are in the table."""
    m, q0 = _mapper(kin)
    a = _action(kin, q0)
    a[9] = 0.010
    with pytest.raises(ControllerFault) as e:
        for _ in range(30):  # 13 mm per step down from 0.20 m
            m.map(a)
    assert e.value.fault.kind is FaultKind.COLLISION
    assert e.value.fault.data["pair"] == ["right_fingers", "table"]
    off, _ = _mapper(kin, collision_margin_m=None)
    for _ in range(30):
        t = off.map(a)
    assert abs(t.ee_pose[9] - 0.010) < 1e-3      # before the check: streamed into the table


def test_a_table_floor_raises_low_targets_onto_it_and_the_result_is_still_checked(kin):
    """``min_tcp_height_m``: the same 10 mm target is streamed at the 21 mm floor (fingertips 6 mm
    above the table, clear of the 5 mm margin), counted; a floor that leaves the fingertips in
    the table still faults on the capsule check."""
    m, q0 = _mapper(kin, min_tcp_height_m=0.021)
    a = _action(kin, q0)
    a[9] = 0.010
    for _ in range(30):
        t = m.map(a)
    assert kin.ee_pose(t.q)[9] == pytest.approx(0.021, abs=1e-3)
    assert t.ee_pose[9] == pytest.approx(0.021)
    assert m.floor_clamps > 0
    assert m.collision.check(t.q).distance_m >= ControllerConfig().collision_margin_m
    low, _ = _mapper(kin, min_tcp_height_m=0.012)
    with pytest.raises(ControllerFault) as e:
        for _ in range(30):
            low.map(a)
    assert e.value.fault.data["pair"] == ["right_fingers", "table"]


def test_start_anchor_streams_the_measured_pose_first_and_fades_the_offset_out(kin):
    """``start_anchor_s``: a policy whose actions sit 10 mm off the measured right TCP (the start bias
    of the MuJoCo policies) is commanded from the measured pose; the offset fades out linearly over
    the span, after which the actions are followed as given. Off, the first command jumps."""
    m, q0 = _mapper(kin, start_anchor_s=0.5)  # 15 steps at 30 Hz
    start = kin.ee_pose(q0)
    a = _action(kin, q0)
    a[8:10] += [0.010, 0.008]  # right TCP 10 mm toward the left arm, 8 mm up
    offsets = []
    for _ in range(20):
        t = m.map(a, a)
        offsets.append(t.ee_pose[7:10] - start[7:10])
    offsets = np.array(offsets) * 1e3
    np.testing.assert_allclose(offsets[0], 0.0, atol=1e-9)  # the first command is the measured pose
    np.testing.assert_allclose(m.start_offset[8:10], [-0.010, -0.008])
    np.testing.assert_allclose(m.start_offset[:3], 0.0, atol=1e-12)  # the left arm was where it was told
    np.testing.assert_allclose(offsets[:16, 1:], np.outer(np.arange(16) / 15, [10.0, 8.0]), atol=1e-6)
    np.testing.assert_allclose(offsets[16:, 1:], [[10.0, 8.0]] * 4, atol=1e-6)
    assert np.all(np.diff(offsets[:, 1]) >= 0)
    plain, _ = _mapper(kin)
    np.testing.assert_allclose((plain.map(a).ee_pose[8:10] - start[8:10]) * 1e3, [10.0, 8.0], atol=1e-6)
    m.reset(q0, np.zeros(2))  # a new run measures its own offset
    assert m.start_offset is None
    assert m.map(_action(kin, q0)).ee_pose[8] == pytest.approx(start[8])
    np.testing.assert_allclose(m.start_offset, 0.0, atol=1e-12)


def test_collision_check_faults_a_joint_space_target_with_the_elbows_together(kin):
    """Joint space: a target with the elbows together faults ``collision``; the free ready posture passes."""
    crossed = np.array([2.101, -0.563, -2.11, -1.25, -2.903, -1.309, -2.895,      # elbows together, found
                        -2.119, -0.861, 1.524, -0.316, 1.55, 1.873, 2.189])      # by seeded sampling
    ee = kin.ee_pose(crossed)
    assert np.linalg.norm(ee[0:3] - ee[7:10]) > 0.3    # TCPs far apart: the TCP guard sees nothing
    m = ActionToJoints(kin, "joint", DT, ControllerConfig())
    m.reset(kin.ready_posture(), np.zeros(2))
    m.map(np.concatenate([kin.ready_posture(), [0.0, 0.0]]))
    m.reset(crossed, np.zeros(2))
    with pytest.raises(ControllerFault) as e:
        m.map(np.concatenate([crossed, [0.0, 0.0]]))
    assert e.value.fault.kind is FaultKind.COLLISION
    pair = e.value.fault.data["pair"]
    assert pair[0].startswith("left_link_") and pair[1].startswith("right_link_")
