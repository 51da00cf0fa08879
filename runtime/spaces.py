"""The policy's 16-element state/action vectors in both state spaces (paper section V-A).

``cartesian`` (the paper's choice): both arms' TCP poses ``x y z qw qx qy qz`` in the robot
base frame ([m], unit quaternion on ``qw >= 0``), then both gripper openings [m]:
``[left pose (7), right pose (7), left gripper, right gripper]``.

``joint`` (the paper's ablation): the 14 arm joints in [rad], in
:data:`ARM_JOINT_NAMES` order (left arm then right, each in physical order 1, 2, 7, 3, 4,
5, 6), then both gripper openings [m].

Element names travel in the ONNX metadata so the runtime never guesses an index.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from vitac.runtime.errors import InputError, describe_array
from vitac.runtime.transforms import canonical_quaternion

StateSpace = Literal["cartesian", "joint"]
STATE_SPACES: tuple[str, ...] = ("cartesian", "joint")
ARMS: tuple[str, str] = ("left", "right")
STATE_DIM = 16

#: YuMi arm joints in physical order per arm (ABB calls the third physical joint "7").
ARM_JOINT_NAMES: tuple[str, ...] = tuple(
    f"yumi_joint_{j}_{side}" for side in ("l", "r") for j in (1, 2, 7, 3, 4, 5, 6)
)
POSE_ELEMENTS = ("x", "y", "z", "qw", "qx", "qy", "qz")
GRIPPER_NAMES = ("left_gripper", "right_gripper")
CARTESIAN_NAMES: tuple[str, ...] = tuple(f"{arm}_{e}" for arm in ARMS for e in POSE_ELEMENTS) + GRIPPER_NAMES
JOINT_NAMES: tuple[str, ...] = ARM_JOINT_NAMES + GRIPPER_NAMES


def element_names(state_space: str) -> tuple[str, ...]:
    """The 16 element names of ``state_space``.

    Raises:
        InputError: unknown state space.
    """
    if state_space == "cartesian":
        return CARTESIAN_NAMES
    if state_space == "joint":
        return JOINT_NAMES
    raise InputError("state_space", f"one of {STATE_SPACES}", repr(state_space))


def _check(name: str, x: np.ndarray, n: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape[-1:] != (n,) or not np.all(np.isfinite(x)):
        raise InputError(name, f"finite (..., {n})", describe_array(x))
    return x


def cartesian_vector(ee_pose: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """``(..., 16)`` cartesian vector from ``ee_pose (..., 14)`` and ``gripper (..., 2)`` [m].

    Quaternions are renormalised onto the ``qw >= 0`` hemisphere.
    """
    ee = _check("ee_pose", ee_pose, 14).copy()
    g = _check("gripper", gripper, 2)
    for off in (3, 10):
        ee[..., off:off + 4] = canonical_quaternion(ee[..., off:off + 4])
    return np.concatenate([ee, g], axis=-1)


def joint_vector(joint_positions: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """``(..., 16)`` joint vector from ``joint_positions (..., 14)`` [rad] and ``gripper (..., 2)`` [m]."""
    return np.concatenate([_check("joint_positions", joint_positions, 14), _check("gripper", gripper, 2)], axis=-1)


def split_cartesian(vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(ee_pose (..., 14), gripper (..., 2))`` of a cartesian vector, quaternions renormalised.

    Policies predict quaternions that are not exactly unit; this is where they are fixed.
    """
    v = _check("cartesian vector", vector, STATE_DIM)
    ee = v[..., :14].copy()
    for off in (3, 10):
        ee[..., off:off + 4] = canonical_quaternion(ee[..., off:off + 4])
    return ee, v[..., 14:].copy()


def arm_pose(ee_pose: np.ndarray, arm: str) -> np.ndarray:
    """The 7-vector pose of ``arm`` ('left' or 'right') from an ``ee_pose (14,)``."""
    i = ARMS.index(arm)
    return np.asarray(ee_pose, dtype=float)[7 * i:7 * i + 7]
