"""Rigid transforms and quaternions, one convention for the whole project.

Quaternions are ``(qw, qx, qy, qz)`` (scalar first, as in the episode file) and are kept on
the ``qw >= 0`` hemisphere. A pose 7-vector is ``(x, y, z, qw, qx, qy, qz)`` with the
position in [m]. ``transform_a_to_b`` is the 4x4 homogeneous pose of frame ``a`` expressed
in frame ``b`` (maths: :math:`T_{b,a}`), so ``p_b = transform_a_to_b @ p_a``.
"""
from __future__ import annotations

import numpy as np

from vitac.runtime.errors import InputError, describe_array


def canonical_quaternion(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) ``(..., 4)`` renormalised and flipped onto ``qw >= 0``.

    Raises:
        InputError: a quaternion has (near) zero or non-finite norm.
    """
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-9):
        raise InputError("quaternion", "finite non-zero (qw, qx, qy, qz)", f"norm {n.ravel()}")
    q = q / n
    return np.where(q[..., :1] < 0.0, -q, q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a quaternion ``(qw, qx, qy, qz)`` (renormalised)."""
    w, x, y, z = canonical_quaternion(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Quaternion ``(qw, qx, qy, qz)``, ``qw >= 0``, of a rotation matrix ``(3, 3)``."""
    r = np.asarray(r, dtype=float)
    t = np.trace(r)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return canonical_quaternion(np.array(q))


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform of a pose ``(x, y, z, qw, qx, qy, qz)``.

    Raises:
        InputError: ``pose`` is not a finite 7-vector.
    """
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise InputError("pose", "finite (7,) x y z qw qx qy qz", describe_array(pose))
    t = np.eye(4)
    t[:3, :3] = quaternion_to_matrix(pose[3:])
    t[:3, 3] = pose[:3]
    return t


def matrix_to_pose(t: np.ndarray) -> np.ndarray:
    """Pose ``(x, y, z, qw, qx, qy, qz)`` of a 4x4 homogeneous transform (``qw >= 0``)."""
    t = np.asarray(t, dtype=float)
    return np.concatenate([t[:3, 3], matrix_to_quaternion(t[:3, :3])])


def rotation_angle_between(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Geodesic angle in [rad] between two rotation matrices."""
    c = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def rotation_about_z(angle: float) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of ``angle`` in [rad] about z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
