"""YuMi kinematics with Pinocchio: TCP forward kinematics, damped least-squares IK, manipulability.

- :mod:`~vitac.runtime.kinematics.config`: :class:`KinematicsConfig` and
  :class:`ManipulabilityConfig`, the bundled robot's constants (no Pinocchio);
- :mod:`~vitac.runtime.kinematics.yumi_kinematics`: :class:`YumiKinematics` (forward
  kinematics, Jacobians, IK of both arms) and :class:`IKResult`;
- :mod:`~vitac.runtime.kinematics.arm_ik`: the Levenberg-Marquardt IK of one arm;
- :mod:`~vitac.runtime.kinematics.manipulability`: Yoshikawa's index and the near-singularity
  alert (paper eq. 1, section IV-B);
- :mod:`~vitac.runtime.kinematics.collision`: :class:`CollisionModel`, capsules bounding the
  links, clearances arm to arm, torso and table (the controller's collision check).

Modules of this package import each other by submodule, never through this file.
"""
from vitac.runtime.kinematics.arm_ik import ArmChain, ArmIKSolution, solve_arm_ik
from vitac.runtime.kinematics.collision import CollisionModel, CollisionReport
from vitac.runtime.kinematics.config import (
    BUNDLED_URDF,
    DEFAULT_TRANSFORM_PAD_TO_TCP,
    READY_POSTURE,
    KinematicsConfig,
    ManipulabilityConfig,
)
from vitac.runtime.kinematics.manipulability import (
    ManipulabilityMonitor,
    ManipulabilityReading,
    ManipulableRobot,
    sample_max_manipulability,
    yoshikawa_manipulability,
)
from vitac.runtime.kinematics.yumi_kinematics import IKResult, YumiKinematics

__all__ = [
    "BUNDLED_URDF",
    "READY_POSTURE",
    "DEFAULT_TRANSFORM_PAD_TO_TCP",
    "KinematicsConfig",
    "IKResult",
    "YumiKinematics",
    "ManipulabilityConfig",
    "ManipulabilityMonitor",
    "ManipulabilityReading",
    "ManipulableRobot",
    "yoshikawa_manipulability",
    "sample_max_manipulability",
    "ArmChain",
    "ArmIKSolution",
    "solve_arm_ik",
    "CollisionModel",
    "CollisionReport",
]
