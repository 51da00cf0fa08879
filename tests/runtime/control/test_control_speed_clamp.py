"""Cartesian step clamp: speed limits in translation and rotation, direction kept, quaternions fixed."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.control.speed_clamp import clamp_pose_step
from vitac.runtime.errors import InputError
from vitac.runtime.transforms import quaternion_to_matrix, rotation_angle_between

DT = 1.0 / 30.0
ID = np.array([1.0, 0.0, 0.0, 0.0])


def _pose(p, q=ID):
    return np.concatenate([np.asarray(p, float), np.asarray(q, float)])


def test_a_fast_step_is_shortened_to_the_speed_limit_along_its_direction():
    """A 1 m/s step becomes 0.4 m/s * dt long, same direction."""
    prev = _pose([0.3, 0.0, 0.2])
    target = _pose([0.3 + 1.0 * DT, 0.0, 0.2 - 0.5 * DT])
    r = clamp_pose_step(prev, target, DT, 0.4, 1.5)
    step = r.pose[:3] - prev[:3]
    assert np.linalg.norm(step) == pytest.approx(0.4 * DT)
    np.testing.assert_allclose(step / np.linalg.norm(step), (target[:3] - prev[:3]) / np.linalg.norm(target[:3] - prev[:3]))
    assert r.clamped and r.speed == pytest.approx(np.hypot(1.0, 0.5))


def test_a_slow_step_passes_unchanged():
    """A step under both limits is returned as asked (quaternion renormalised)."""
    prev = _pose([0.3, 0.0, 0.2])
    target = _pose([0.3 + 0.1 * DT, 0.0, 0.2], [2.0, 0.0, 0.0, 0.0])
    r = clamp_pose_step(prev, target, DT)
    np.testing.assert_allclose(r.pose, _pose(target[:3]))
    assert not r.clamped


def test_a_fast_rotation_is_limited_along_the_slerp_arc():
    """A 90 deg turn in one step turns by at most max_angular_speed * dt about the same axis."""
    prev = _pose([0.3, 0.0, 0.2])
    q90 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    r = clamp_pose_step(prev, _pose([0.3, 0.0, 0.2], q90), DT, 0.4, 1.5)
    angle = rotation_angle_between(quaternion_to_matrix(ID), quaternion_to_matrix(r.pose[3:]))
    assert angle == pytest.approx(1.5 * DT, rel=1e-6)
    assert r.pose[6] > 0 and abs(r.pose[4]) < 1e-12 and abs(r.pose[5]) < 1e-12


def test_non_finite_poses_are_refused_with_the_argument_name():
    """A NaN target raises InputError naming 'target'."""
    with pytest.raises(InputError, match="target"):
        clamp_pose_step(_pose([0, 0, 0]), np.full(7, np.nan), DT)
