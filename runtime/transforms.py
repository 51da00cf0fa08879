"""Rigid transforms, rotations and quaternions: the project's one implementation of each.

Convention, stated here once and used everywhere: a quaternion is the 4-vector
``(qw, qx, qy, qz)`` (scalar first, as in the episode file), unit norm, kept on the
``qw >= 0`` hemisphere (``q`` and ``-q`` are the same rotation). A pose 7-vector is
``(x, y, z, qw, qx, qy, qz)`` with the position in [m]. ``transform_a_to_b`` is the 4x4
homogeneous pose of frame ``a`` expressed in frame ``b`` (maths: :math:`T_{b,a}`), so
``p_b = transform_a_to_b @ p_a``. Rotation matrices are ``(3, 3)``, angles in [rad].
"""
from __future__ import annotations

import math

import numpy as np

from vitac.runtime.errors import InputError, describe_array

__all__ = [
    "canonical_quaternion",
    "align_quaternion_signs",
    "quaternion_angle_between",
    "slerp",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "pose_to_matrix",
    "matrix_to_pose",
    "rotation_angle_between",
    "rotation_vector_between",
    "rotation_about_axis",
    "rotation_about_z",
]


# ---------------------------------------------------------------------------- quaternions
def canonical_quaternion(q: np.ndarray) -> np.ndarray:
    r"""Quaternion(s) ``(..., 4)`` renormalised and flipped onto the ``qw >= 0`` hemisphere.

    :math:`\hat q = \operatorname{sign}(q_w)\, q / \|q\|` (``sign(0) = +1``).

    Args:
        q: quaternion(s) ``(..., 4)``, any non-zero norm.

    Raises:
        InputError: a quaternion has (near) zero or non-finite norm.
    """
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-9):
        raise InputError("quaternion", "finite non-zero (qw, qx, qy, qz)", f"norm {n.ravel()}")
    q = q / n
    return np.where(q[..., :1] < 0.0, -q, q)


def align_quaternion_signs(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    r"""Quaternions ``(..., 4)`` flipped onto the hemisphere of ``reference`` ``(4,)``.

    :math:`q_i \leftarrow -q_i` where :math:`\langle q_i, q_{ref} \rangle < 0`; no
    renormalisation. Makes a weighted sum of quaternions meaningful (temporal ensembling).
    """
    return np.where((q @ reference)[..., None] < 0, -q, q)


def quaternion_angle_between(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    r"""Angle in [rad], in ``[0, pi]``, of the rotation taking unit ``q0`` to unit ``q1``.

    :math:`\theta = 2 \arccos(\operatorname{clip}(|\langle q_0, q_1 \rangle|, 0, 1))`,
    the same for ``q1`` and ``-q1``. The inputs are not renormalised (pass them through
    :func:`canonical_quaternion` first when they may not be unit).

    Args:
        q0: unit quaternion(s) ``(..., 4)``.
        q1: unit quaternion(s) ``(..., 4)`` (broadcast against ``q0``).

    Returns:
        angle(s) ``(...)`` [rad] (a numpy scalar for single quaternions).
    """
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(q0 * q1, axis=-1)), 0.0, 1.0))


def slerp(q0: np.ndarray, q1: np.ndarray, fraction: float) -> np.ndarray:
    r"""Spherical linear interpolation between two quaternions ``(4,)``, along the shortest arc.

    Both are canonicalised first, and ``q1`` flipped onto ``q0``'s hemisphere; with
    :math:`\cos\theta = \langle q_0, q_1 \rangle`,

    .. math:: q(f) = \frac{\sin((1 - f)\theta)\, q_0 + \sin(f\theta)\, q_1}{\sin\theta},

    or the renormalised linear blend :math:`q_0 + f (q_1 - q_0)` when
    :math:`\cos\theta > 0.9995` (nearly equal). The result is canonical.

    Args:
        q0: the quaternion at ``fraction = 0`` (need not be unit).
        q1: the quaternion at ``fraction = 1`` (need not be unit).
        fraction: position along the arc [-], 0..1.

    Raises:
        InputError: a quaternion has (near) zero or non-finite norm.
    """
    q0, q1 = canonical_quaternion(q0), canonical_quaternion(q1)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        return canonical_quaternion(q0 + fraction * (q1 - q0))
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    return canonical_quaternion((np.sin((1.0 - fraction) * theta) * q0 + np.sin(fraction * theta) * q1) / s)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    r"""Rotation matrix ``(3, 3)`` of a quaternion ``(4,)`` (renormalised first).

    .. math:: R = \begin{pmatrix}
        1 - 2(y^2 + z^2) & 2(xy - zw) & 2(xz + yw) \\
        2(xy + zw) & 1 - 2(x^2 + z^2) & 2(yz - xw) \\
        2(xz - yw) & 2(yz + xw) & 1 - 2(x^2 + y^2) \end{pmatrix}

    Raises:
        InputError: the quaternion has (near) zero or non-finite norm.
    """
    w, x, y, z = canonical_quaternion(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    r"""Canonical quaternion ``(4,)`` of a rotation matrix ``(3, 3)``.

    Shepperd's method: from the trace when :math:`\operatorname{tr} R > 0`
    (:math:`s = 2\sqrt{1 + \operatorname{tr} R}`, :math:`q_w = s/4`,
    :math:`q_x = (R_{21} - R_{12})/s`, ...), else from the largest diagonal element.
    """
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


# ---------------------------------------------------------------------------- poses
def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform of a pose 7-vector (position [m], quaternion renormalised).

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
    """Pose 7-vector (position [m], canonical quaternion) of a 4x4 homogeneous transform."""
    t = np.asarray(t, dtype=float)
    return np.concatenate([t[:3, 3], matrix_to_quaternion(t[:3, :3])])


# ---------------------------------------------------------------------------- rotation matrices
def rotation_angle_between(r_a: np.ndarray, r_b: np.ndarray) -> float:
    r"""Geodesic angle in [rad] between two rotation matrices ``(3, 3)``.

    :math:`\theta = \arccos(\operatorname{clip}((\operatorname{tr}(R_a^T R_b) - 1) / 2, -1, 1))`.
    """
    c = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def rotation_vector_between(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    r"""Rotation vector ``(3,)`` [rad], world frame, taking orientation ``q0`` to ``q1``.

    The log map of :math:`R = R_1 R_0^T`:
    :math:`\theta = \arccos(\operatorname{clip}((\operatorname{tr} R - 1)/2, -1, 1))`,
    :math:`a = (R_{21} - R_{12}, R_{02} - R_{20}, R_{10} - R_{01})`, result
    :math:`\theta\, a / \|a\|`; zero when :math:`\|a\| < 10^{-12}` (no rotation; also at
    :math:`\theta = \pi`, where the axis is not recovered).

    Args:
        q0: the start orientation, quaternion ``(4,)`` (renormalised).
        q1: the end orientation, quaternion ``(4,)`` (renormalised).
    """
    r = quaternion_to_matrix(q1) @ quaternion_to_matrix(q0).T
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(c))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.zeros(3)
    return axis / s * angle


def rotation_about_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    r"""Rotation matrix ``(3, 3)`` of ``angle`` [rad] about ``axis`` ``(3,)`` (renormalised).

    Rodrigues: :math:`R = I + \sin\theta\, K + (1 - \cos\theta)\, K^2`, with :math:`K`
    the cross-product matrix of the unit axis.
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def rotation_about_z(angle: float) -> np.ndarray:
    r"""Rotation matrix ``(3, 3)`` of ``angle`` [rad] about z.

    :math:`R_z(\theta) = ((\cos\theta, -\sin\theta, 0), (\sin\theta, \cos\theta, 0), (0, 0, 1))`.
    """
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
