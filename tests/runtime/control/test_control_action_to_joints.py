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
    m, q0 = _mapper(kin, hold_arm="left", min_tcp_separation_m=0.05)
    a = _action(kin, q0)
    a[7:10] = a[0:3] + np.array([0.0, -0.02, 0.0])  # 20 mm from the holding TCP
    for _ in range(20):  # the speed clamp approaches it 13 mm per step
        t = m.map(a)
        gap = np.linalg.norm(t.ee_pose[7:10] - t.ee_pose[0:3])
        assert gap >= 0.05 - 1e-9
    np.testing.assert_allclose(gap, 0.05, atol=1e-6)
    assert m.separation_clamps > 0
    off, _ = _mapper(kin, hold_arm="left", min_tcp_separation_m=None)
    for _ in range(20):
        t = off.map(a)
    assert np.linalg.norm(t.ee_pose[7:10] - t.ee_pose[0:3]) < 0.03
