"""YuMi's joints in EGM's layout: ABB axes 1-6 in ``joints``, physical axis 7 in ``externalJoints[0]``, degrees.

Our vectors are :data:`vitac.runtime.spaces.ARM_JOINT_NAMES` order (1, 2, 7, 3, 4, 5, 6 per
arm) in [rad] (``shared/reference/yumi-kinematics.md``); ``abb-robot-client`` does not remap
axis 7, we do.
"""
from __future__ import annotations

import numpy as np

from vitac.runtime.errors import InputError, describe_array

__all__ = ["EGM_JOINT_ORDER", "EGM_EXTERNAL_AXIS", "egm_to_joints", "joints_to_egm"]

#: For one arm: position in our 7-vector (1, 2, 7, 3, 4, 5, 6) of each EGM joint (ABB axes 1-6).
EGM_JOINT_ORDER = (0, 1, 3, 4, 5, 6)
#: Position in our 7-vector of the value EGM carries in externalJoints[0] (physical axis 7).
EGM_EXTERNAL_AXIS = 2


def egm_to_joints(joints_deg: np.ndarray, external_deg: np.ndarray | None) -> np.ndarray:
    """One arm's (7,) joints [rad] in our order from EGM's 6 joints and external axis [deg].

    Raises:
        InputError: fewer than 6 joints, or no external axis (axis 7 missing).
    """
    j = np.asarray(joints_deg, dtype=float).reshape(-1)
    if j.size < 6:
        raise InputError("EgmRobot.feedBack.joints", "6 values [deg] (ABB axes 1-6)", describe_array(j))
    e = np.asarray(external_deg if external_deg is not None else [], dtype=float).reshape(-1)
    if e.size < 1:
        raise InputError("EgmRobot.feedBack.externalJoints", "axis 7 of YuMi [deg]", describe_array(e))
    q = np.empty(7)
    q[list(EGM_JOINT_ORDER)] = j[:6]
    q[EGM_EXTERNAL_AXIS] = e[0]
    return np.deg2rad(q)


def joints_to_egm(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """EGM (joints (6,), external (1,)) [deg] of one arm's (7,) joints in our order [rad]."""
    q = np.rad2deg(np.asarray(q, dtype=float).reshape(7))
    return q[list(EGM_JOINT_ORDER)], q[[EGM_EXTERNAL_AXIS]]
