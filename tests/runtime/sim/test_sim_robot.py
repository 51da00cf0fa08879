"""Simulated robot: tracking lag with feed-forward, joint/velocity limits, grippers, sim clock."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.sim.robot import SimRobot
from vitac.runtime.sim.sim_config import SimRobotConfig

LOWER, UPPER = -np.ones(14), np.ones(14)
VMAX = np.full(14, 2.0)


def _robot(**cfg) -> SimRobot:
    return SimRobot(LOWER, UPPER, VMAX, np.zeros(14), np.zeros(2), SimRobotConfig(**cfg))


def test_joints_track_the_command_with_a_first_order_lag():
    """After one time constant ~63 % of a small step is done; after 10 it has converged."""
    r = _robot(tracking_time_constant_s=0.02)
    r.command_joints(np.full(14, 0.01))
    for _ in range(5):  # 5 x 4 ms = one time constant
        r.step()
    q = r.read_state().joint_positions
    assert np.all((q > 0.55e-2) & (q < 0.72e-2))
    for _ in range(50):
        r.step()
    assert np.allclose(r.read_state().joint_positions, 0.01, atol=1e-5)


def test_velocity_feed_forward_removes_the_ramp_lag():
    """On a ramp, feed-forward leaves at most one servo period of lag; without it the lag is ~v*tau."""
    errs = []
    for ff in (True, False):
        r = _robot(tracking_time_constant_s=0.02)
        v = 0.1
        for k in range(100):
            t = (k + 1) * r.servo_period
            r.command_joints(np.full(14, v * t), np.full(14, v) if ff else None)
            r.step()
        errs.append(abs(v * (100 * r.servo_period) - r.read_state().joint_positions[0]))
    assert errs[0] <= 0.1 * 0.004 * 1.01 and errs[1] == pytest.approx(0.1 * 0.02, rel=0.3)


def test_speed_is_limited_and_positions_are_clipped_to_the_limits():
    """A far command moves at most velocity_limit * dt per step and stops at the joint limit."""
    r = _robot()
    sent = r.command_joints(np.full(14, 5.0))
    assert np.all(sent == UPPER)
    r.step()
    assert np.all(np.abs(r.read_state().joint_positions) <= VMAX * r.servo_period + 1e-12)
    for _ in range(500):
        r.step()
    assert np.all(r.read_state().joint_positions <= UPPER)


def test_limit_violations_are_recorded_once_per_command():
    """A command outside the limits is a position violation naming the joint; too fast a velocity too."""
    r = _robot()
    r.command_joints(np.r_[1.5, np.zeros(13)], np.r_[np.zeros(13), 3.0])
    got = r.take_violations()
    assert [(v.kind, v.joint) for v in got] == [("position", "yumi_joint_1_l"), ("velocity", "yumi_joint_6_r")]
    assert r.take_violations() == [] and len(r.violations) == 2
    assert "yumi_joint_1_l" in str(got[0])


def test_grippers_lag_and_stop_on_what_they_pinch():
    """Grippers move toward the command at bounded speed and never close below the obstruction."""
    r = _robot(gripper_speed_max_m_s=0.05)
    r.command_grippers(np.array([0.02, 0.2]))
    r.step()
    assert np.all(r.read_state().gripper <= 0.05 * r.servo_period + 1e-12)
    for _ in range(500):
        r.step()
    assert np.allclose(r.read_state().gripper, [0.02, r.config.gripper_max_opening_m])
    r.set_gripper_obstruction(np.array([0.004, 0.0]))
    r.command_grippers(np.zeros(2))
    for _ in range(500):
        r.step()
    assert np.allclose(r.read_state().gripper, [0.004, 0.0])


def test_clock_is_the_sim_clock():
    """Timestamps advance by one servo period per step and not otherwise."""
    r = _robot(servo_rate_hz=250)
    assert r.read_state().timestamp == 0.0
    for _ in range(25):
        r.step()
    assert r.read_state().timestamp == pytest.approx(0.1) and r.read_state().timestamp == r.time_s


def test_bad_commands_raise_input_errors():
    """Wrong shape or non-finite commands are InputErrors naming the argument."""
    r = _robot()
    with pytest.raises(InputError, match="positions"):
        r.command_joints(np.zeros(7))
    with pytest.raises(InputError, match="velocities"):
        r.command_joints(np.zeros(14), np.full(14, np.nan))
    with pytest.raises(InputError, match="openings"):
        r.command_grippers(np.zeros(3))
