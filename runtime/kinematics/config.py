"""Configuration of the YuMi kinematics and of its manipulability alert (validated, no Pinocchio).

:class:`KinematicsConfig` (robot description, TCP and pad frames, IK settings) holds a
:class:`ManipulabilityConfig` (the near-singularity alert of paper section IV-B); the
bundled robot's constants (:data:`BUNDLED_URDF`, :data:`READY_POSTURE`,
:data:`DEFAULT_TRANSFORM_PAD_TO_TCP`) are the defaults.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from vitac.runtime.assets import ASSETS_DIR
from vitac.runtime.config import ConfigModel
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS

__all__ = ["BUNDLED_URDF", "READY_POSTURE", "DEFAULT_TRANSFORM_PAD_TO_TCP", "KinematicsConfig",
           "ManipulabilityConfig"]

#: The bundled kinematics-only YuMi description.
BUNDLED_URDF: Path = ASSETS_DIR / "yumi.urdf"

#: Default pad frame in the TCP frame, pose ``(x, y, z, qw, qx, qy, qz)``, origin at the TCP.
#: In gripper words: image ``u`` (pad x) along the gripper's y axis (the object's direction
#: through the fingers), image ``v`` (pad y) along the gripper's z axis towards the finger
#: opening, pad normal (pad z) along the closing direction. The bundled TCP frame has its z
#: pointing back into the gripper (see the URDF), so in TCP axes: pad x = -y_tcp,
#: pad y = -z_tcp, pad z = +x_tcp, i.e. rotation ``[[0, 0, 1], [-1, 0, 0], [0, -1, 0]]``.
#: At the ready posture (TCP = identity) that is u -> -y world, v -> down, normal -> +x world.
#: Used by the completion labels (paper eq. 7, ``p_t = T_gripper^world p_t^gripper``).
DEFAULT_TRANSFORM_PAD_TO_TCP: tuple[float, ...] = (0.0, 0.0, 0.0, 0.5, -0.5, 0.5, -0.5)

#: Ready posture (14,) [rad] in ARM_JOINT_NAMES order, for the bundled URDF: both grippers
#: point straight down with the closing direction along world x, TCP orientation = identity;
#: left TCP at (0.42, 0.10, 0.20) m, right TCP at (0.42, -0.05, 0.20) m (within 0.1 mm, 1e-4
#: rad), 0.20 m above the table. Manipulability there is about 0.69 (left) and 0.70 (right) of
#: the sampled maximum; every joint is at least 0.62 rad from its limits; the right arm
#: reaches the whole tracing corridor along -y from here by warm-started IK (tests).
READY_POSTURE: tuple[float, ...] = (
    -1.5175, -1.6401, 1.1110, 0.7255, 2.4337, 1.7893, 2.2938,     # left  1, 2, 7, 3, 4, 5, 6
    1.5961, -1.4515, -1.2489, 0.6736, -2.3713, 1.7289, -2.0806,   # right 1, 2, 7, 3, 4, 5, 6
)


class ManipulabilityConfig(ConfigModel):
    """How the near-singularity alert is computed (paper section IV-B).

    Attributes:
        lambda_w: alert ratio ``lambda_w``; alert when ``w < lambda_w * w_max`` (paper: 0.2).
        w_max_source: ``"sampled"``, ``"config"`` or ``"running"``
            (:mod:`vitac.runtime.kinematics.manipulability`).
        w_max: arm -> ``w_max`` used with ``w_max_source="config"``.
        samples: number of random configurations per arm for ``"sampled"``.
        refine_steps: hill-climbing steps per start after sampling for ``"sampled"`` (0 = none).
        refine_starts: how many of the best samples the hill climbing starts from.
        refine_step_rad: standard deviation of a hill-climbing step [rad].
        seed: random seed for ``"sampled"``.
    """

    lambda_w: float = Field(0.2, gt=0.0, lt=1.0)
    w_max_source: Literal["sampled", "config", "running"] = "sampled"
    w_max: dict[str, float] | None = None
    samples: int = Field(2000, ge=10)
    refine_steps: int = Field(250, ge=0)
    refine_step_rad: float = Field(0.1, gt=0.0)
    refine_starts: int = Field(4, ge=1)
    seed: int = 0

    @model_validator(mode="after")
    def _w_max_given(self) -> "ManipulabilityConfig":
        if self.w_max is not None:
            if set(self.w_max) != set(ARMS):
                raise ValueError(f"w_max must name exactly the arms {ARMS}, got {sorted(self.w_max)}")
            bad = {a: v for a, v in self.w_max.items() if not (np.isfinite(v) and v > 0.0)}
            if bad:
                raise ValueError(f"w_max values must be finite and > 0, got {bad}")
        if self.w_max_source == "config" and self.w_max is None:
            raise ValueError("w_max_source='config' needs w_max for both arms, e.g. {'left': 0.1, 'right': 0.1}")
        return self


class KinematicsConfig(ConfigModel):
    """Which robot description, frames and IK settings (validated at construction).

    Attributes:
        urdf: URDF file; None = the bundled YuMi (:data:`BUNDLED_URDF`).
        tcp_frames: arm -> name of the TCP frame in the URDF.
        transform_pad_to_tcp: arm -> pose 7-vector ``x y z qw qx qy qz`` of the tactile pad frame
            in the TCP frame ([m]); default :data:`DEFAULT_TRANSFORM_PAD_TO_TCP`.
        urdf_joint_names: our joint name -> the URDF's joint name, for descriptions that name
            the arm joints differently (unlisted joints keep our names).
        ready_posture: (14,) [rad] in ARM_JOINT_NAMES order; None = :data:`READY_POSTURE`.
        damping: constant LM damping ``lambda_bar`` (keeps singular steps bounded).
        error_damping: weight of ``||e||^2`` in the LM damping (Sugihara 2011).
        max_iterations: IK iterations per arm.
        position_tolerance_m: success when the TCP position error is below this [m].
        rotation_tolerance_rad: ... and the TCP rotation error below this [rad].
        max_step_rad: largest joint change of one IK iteration [rad].
        posture_gain: fraction of the way back to the ready posture requested in the null
            space of the TCP task (0 = off). Keeps the redundant (elbow) DoF from
            drifting towards the limits over long warm-started motions. Applied on the first
            iteration of each solve only (later iterations remove the small task error its
            curvature causes), each joint's pull bounded by ``posture_step_rad`` [rad].
        posture_step_rad: largest null-space posture pull per solve and joint [rad].
        restarts: retries of a failed arm from uniform random configurations (0 = off; see
            :mod:`vitac.runtime.kinematics.yumi_kinematics` before turning it on).
        restart_seed: seed of the restart configurations (each call starts from it afresh).
        limit_margin_rad: IK keeps every joint this far inside the URDF limits [rad]
            (``lower``/``upper`` still report the URDF's own limits).
        stall_iterations: stop after this many consecutive iterations whose error decrease is
            below ``stall_ratio`` of the error (an unreachable target).
        stall_ratio: relative decrease of ``||e||^2`` counted as no progress.
        manipulability: the alert settings (:class:`ManipulabilityConfig`).
    """

    urdf: Path | None = None
    tcp_frames: dict[str, str] = Field(default_factory=lambda: {"left": "yumi_tcp_l", "right": "yumi_tcp_r"})
    transform_pad_to_tcp: dict[str, list[float]] = Field(
        default_factory=lambda: {arm: list(DEFAULT_TRANSFORM_PAD_TO_TCP) for arm in ARMS})
    urdf_joint_names: dict[str, str] = Field(default_factory=dict)
    ready_posture: list[float] | None = None
    damping: float = Field(1e-6, gt=0.0)
    error_damping: float = Field(1.0, ge=0.0)
    max_iterations: int = Field(200, ge=1)
    position_tolerance_m: float = Field(1e-5, gt=0.0)
    rotation_tolerance_rad: float = Field(1e-4, gt=0.0)
    max_step_rad: float = Field(0.5, gt=0.0)
    posture_gain: float = Field(0.05, ge=0.0, le=1.0)
    posture_step_rad: float = Field(0.01, gt=0.0)
    restarts: int = Field(0, ge=0)
    restart_seed: int = 0
    limit_margin_rad: float = Field(0.0, ge=0.0, le=0.2)
    stall_iterations: int = Field(10, ge=1)
    stall_ratio: float = Field(1e-4, ge=0.0, lt=1.0)
    manipulability: ManipulabilityConfig = Field(default_factory=ManipulabilityConfig)

    @field_validator("tcp_frames", "transform_pad_to_tcp")
    @classmethod
    def _both_arms(cls, v: dict) -> dict:
        if set(v) != set(ARMS):
            raise ValueError(f"must name exactly the arms {ARMS}, got {sorted(v)}")
        return v

    @field_validator("transform_pad_to_tcp")
    @classmethod
    def _poses(cls, v: dict[str, list[float]]) -> dict[str, list[float]]:
        for arm, pose in v.items():
            p = np.asarray(pose, dtype=float)
            if p.shape != (7,) or not np.all(np.isfinite(p)) or abs(np.linalg.norm(p[3:]) - 1.0) > 1e-6:
                raise ValueError(f"{arm}: expected a pose 7-vector x y z qw qx qy qz, unit quaternion, got {pose}")
        return v

    @field_validator("urdf_joint_names")
    @classmethod
    def _known_joints(cls, v: dict[str, str]) -> dict[str, str]:
        unknown = sorted(set(v) - set(ARM_JOINT_NAMES))
        if unknown:
            raise ValueError(f"keys must be arm joint names {ARM_JOINT_NAMES}, unknown: {unknown}")
        return v

    @field_validator("ready_posture")
    @classmethod
    def _ready(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (len(v) != 14 or not np.all(np.isfinite(v))):
            raise ValueError(f"expected 14 finite joint positions [rad] in ARM_JOINT_NAMES order, got {v}")
        return v

    @model_validator(mode="after")
    def _urdf_exists(self) -> "KinematicsConfig":
        if self.urdf is not None and not Path(self.urdf).is_file():
            raise ValueError(f"URDF file does not exist: {self.urdf}")
        return self
