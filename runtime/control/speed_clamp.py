"""Cartesian step clamp: keep the TCP under its speed limits between two policy steps.

The paper's follower runs with the end-effector velocity limited to 400 mm/s (section
IV-B, robot side). Per policy step of ``dt`` [s] the commanded pose may move at most
``max_speed * dt`` [m] and turn at most ``max_angular_speed * dt`` [rad] from the previous
command; a larger step is shortened along the straight line / the slerp arc, keeping its
direction. Quaternions are renormalised onto ``qw >= 0`` first (policies predict
quaternions that are not exactly unit).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from vitac.runtime.errors import InputError, describe_array
from vitac.runtime.transforms import canonical_quaternion, quaternion_angle_between, slerp

__all__ = ["ClampResult", "clamp_pose_step"]


@dataclasses.dataclass(frozen=True)
class ClampResult:
    """A clamped pose step.

    Attributes:
        pose: the clamped pose ``x y z qw qx qy qz``.
        speed: translation speed of the requested step [m/s] (before clamping).
        angular_speed: rotation speed of the requested step [rad/s] (before clamping).
        clamped: whether the step was shortened.
    """

    pose: np.ndarray
    speed: float
    angular_speed: float
    clamped: bool


def clamp_pose_step(previous: np.ndarray, target: np.ndarray, dt: float, max_speed: float = 0.4,
                    max_angular_speed: float = 1.5) -> ClampResult:
    """Shorten the step ``previous -> target`` so that it respects both speed limits.

    Args:
        previous: the last commanded pose ``x y z qw qx qy qz`` ([m], unit quaternion).
        target: the requested pose (quaternion need not be unit).
        dt: time of the step in [s] (one policy period, 1/30 s).
        max_speed: translation limit in [m/s].
        max_angular_speed: rotation limit in [rad/s].

    Raises:
        InputError: a pose is not a finite 7-vector or has a zero quaternion, or ``dt <= 0``.
    """
    previous = np.asarray(previous, dtype=float)
    target = np.asarray(target, dtype=float)
    for name, p in (("previous", previous), ("target", target)):
        if p.shape != (7,) or not np.all(np.isfinite(p)):
            raise InputError(name, "finite pose (7,) x y z qw qx qy qz", describe_array(p))
    if not dt > 0.0:
        raise InputError("dt", "a positive step time [s]", repr(dt))
    q0, q1 = canonical_quaternion(previous[3:]), canonical_quaternion(target[3:])
    delta = target[:3] - previous[:3]
    distance = float(np.linalg.norm(delta))
    angle = float(quaternion_angle_between(q0, q1))
    f_lin = min(1.0, max_speed * dt / distance) if distance > 0.0 else 1.0
    f_rot = min(1.0, max_angular_speed * dt / angle) if angle > 0.0 else 1.0
    # Each component is shortened on its own: a fast rotation does not slow the translation.
    pose = np.concatenate([previous[:3] + f_lin * delta, slerp(q0, q1, f_rot) if f_rot < 1.0 else q1])
    return ClampResult(pose=pose, speed=distance / dt, angular_speed=angle / dt, clamped=(f_lin < 1.0 or f_rot < 1.0))
