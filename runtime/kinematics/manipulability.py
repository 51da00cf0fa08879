"""Yoshikawa manipulability and the near-singularity alert of the teleoperation aid (paper eq. 1).

The index of one arm is

    w(q) = sqrt(det(J(q) J(q)^T))                                   (paper eq. 1)

with ``J`` the (6, 7) Jacobian of the arm's TCP. ``w`` does not depend on the frame the
Jacobian is expressed in, nor on the reference point (both change ``J`` by a matrix of
determinant 1), so the world-aligned TCP Jacobian of
:meth:`~vitac.runtime.kinematics.yumi_kinematics.YumiKinematics.jacobian` gives the same value
as any other. Its unit is that of ``det(J J^T)^(1/2)`` with ``J`` mixing [m/rad] (linear rows) and [1]
(angular rows): compare ``w`` only with ``w`` of the same robot.

The alert (paper section IV-B, "Teleoperator side") fires when ``w < lambda_w * w_max``
with ``lambda_w = 0.2``. How ``w_max`` is obtained is the setting
:attr:`~vitac.runtime.kinematics.config.ManipulabilityConfig.w_max_source`:

- ``"sampled"`` (default): per arm, the largest ``w`` over ``samples`` joint configurations
  drawn uniformly within the joint limits with the fixed ``seed``, then improved by
  ``refine_steps`` steps of random hill climbing (Gaussian steps of ``refine_step_rad``
  annealed to a tenth, clamped to the limits) from each of the ``refine_starts`` best
  samples; computed when a monitor is built (about 0.2 s, once per process and robot
  description). On the bundled YuMi the defaults give ``w_max`` = 0.0492 for either arm
  (0.04922 to 0.04925 over seeds; plain sampling of 5,000 configurations gives 0.0482).
  ``w`` does not depend on joint 1 nor on the last joint, so both YuMi arms share it. An
  underestimate only makes the alert later.
- ``"config"``: the fixed per-arm values of
  :attr:`~vitac.runtime.kinematics.config.ManipulabilityConfig.w_max` (e.g. a value measured
  on the real set-up, or the paper's own maximum).
- ``"running"``: the running maximum over the session, starting from ``w`` at the ready
  posture, so the first readings do not alert merely because nothing larger was seen yet.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Protocol

import numpy as np

from vitac.runtime.errors import InputError, describe_array
from vitac.runtime.kinematics.config import KinematicsConfig, ManipulabilityConfig
from vitac.runtime.spaces import ARMS

__all__ = ["ManipulabilityReading", "ManipulabilityMonitor", "ManipulableRobot", "yoshikawa_manipulability",
           "sample_max_manipulability"]


class ManipulableRobot(Protocol):
    """What the monitor reads of a robot model (:class:`YumiKinematics` is one).

    A protocol, so this module needs no import of the model that builds monitors
    (:meth:`~vitac.runtime.kinematics.yumi_kinematics.YumiKinematics.manipulability_monitor`).

    Attributes:
        config: the model's :class:`KinematicsConfig` (TCP frames, joint names, alert settings).
        urdf: the robot description loaded.
        lower, upper: (14,) joint limits [rad].
    """

    config: KinematicsConfig
    urdf: Path
    lower: np.ndarray
    upper: np.ndarray

    def ready_posture(self) -> np.ndarray:
        """The (14,) ready posture [rad]."""

    def arm_slice(self, arm: str) -> slice:
        """The slice of ``arm``'s 7 joints in a (14,) joint vector."""

    def manipulability(self, q: np.ndarray, arm: str) -> float:
        """Yoshikawa index of ``arm`` at ``q`` (14,) [rad]."""


#: "sampled" maxima already computed in this process, keyed by robot description and settings.
_SAMPLED_CACHE: dict[tuple, dict[str, float]] = {}


def yoshikawa_manipulability(jacobian: np.ndarray) -> float:
    """Yoshikawa index ``sqrt(det(J J^T))`` of a (6, n) Jacobian (paper eq. 1); 0 at a singularity.

    Args:
        jacobian: (6, n) Jacobian, n >= 6, linear rows in [m/rad], angular rows in [1].

    Raises:
        InputError: not a finite (6, n) array with n >= 6.
    """
    j = np.asarray(jacobian, dtype=float)
    if j.ndim != 2 or j.shape[0] != 6 or j.shape[1] < 6 or not np.all(np.isfinite(j)):
        raise InputError("jacobian", "finite (6, n >= 6)", describe_array(j))
    det = float(np.linalg.det(j @ j.T))
    return float(np.sqrt(det)) if det > 0.0 else 0.0


@dataclasses.dataclass(frozen=True)
class ManipulabilityReading:
    """One evaluation of the alert rule for both arms.

    Attributes:
        w: arm -> manipulability ``w(q)``.
        w_max: arm -> the ``w_max`` in force.
        ratio: arm -> ``w / w_max``.
        alert: arm -> ``w < lambda_w * w_max``.
    """

    w: dict[str, float]
    w_max: dict[str, float]
    ratio: dict[str, float]
    alert: dict[str, bool]

    @property
    def any_alert(self) -> bool:
        """True when either arm is near a singularity."""
        return any(self.alert.values())

    def to_dict(self) -> dict[str, dict[str, float | bool]]:
        """JSON-able ``{"w": {...}, "w_max": {...}, "ratio": {...}, "alert": {...}}``."""
        return {"w": dict(self.w), "w_max": dict(self.w_max), "ratio": dict(self.ratio), "alert": dict(self.alert)}


def sample_max_manipulability(kinematics: ManipulableRobot, arm: str, samples: int, seed: int,
                              refine_steps: int = 0, refine_step_rad: float = 0.1, refine_starts: int = 1) -> float:
    """Largest ``w`` of ``arm`` over ``samples`` uniform random configurations within its limits,
    then ``refine_steps`` of random hill climbing from each of the ``refine_starts`` best
    samples (module docstring)."""
    rng = np.random.default_rng(seed)
    q = kinematics.ready_posture()
    sl = kinematics.arm_slice(arm)
    lo, up = kinematics.lower[sl], kinematics.upper[sl]
    draws = rng.uniform(lo, up, size=(samples, 7))
    ws = np.empty(samples)
    for k, row in enumerate(draws):
        q[sl] = row
        ws[k] = kinematics.manipulability(q, arm)
    best = float(ws.max())
    if refine_steps == 0:
        return best
    scale = np.linspace(1.0, 0.1, refine_steps)[:, None]             # annealed step size
    for start in np.argsort(ws)[::-1][:refine_starts]:
        best_q, best_w = draws[start].copy(), float(ws[start])
        for step in rng.normal(0.0, refine_step_rad, size=(refine_steps, 7)) * scale:
            q[sl] = np.minimum(np.maximum(best_q + step, lo), up)
            w = kinematics.manipulability(q, arm)
            if w > best_w:
                best_w, best_q = w, q[sl].copy()
        best = max(best, best_w)
    return best


class ManipulabilityMonitor:
    """Evaluates ``w < lambda_w * w_max`` for both arms (paper eq. 1 and section IV-B).

    Build once (``"sampled"`` costs a fraction of a second), then call :meth:`update` with each
    joint reading; :attr:`w_max` says which maxima are in force.
    """

    def __init__(self, kinematics: ManipulableRobot, config: ManipulabilityConfig | None = None):
        self.kinematics = kinematics
        self.config = config if config is not None else kinematics.config.manipulability
        c = self.config
        if c.w_max_source == "config":
            given = c.w_max or {}
            self.w_max = {arm: float(given[arm]) for arm in ARMS}
        elif c.w_max_source == "sampled":
            key = (kinematics.urdf.read_bytes(), tuple(sorted(kinematics.config.tcp_frames.items())),
                   tuple(sorted(kinematics.config.urdf_joint_names.items())), c.samples, c.seed, c.refine_steps,
                   c.refine_step_rad, c.refine_starts)
            if key not in _SAMPLED_CACHE:                     # same robot, same settings: same maxima
                _SAMPLED_CACHE[key] = {arm: sample_max_manipulability(kinematics, arm, c.samples, c.seed + i,
                                                                      c.refine_steps, c.refine_step_rad,
                                                                      c.refine_starts)
                                       for i, arm in enumerate(ARMS)}
            self.w_max = dict(_SAMPLED_CACHE[key])
        else:
            self.reset()

    def reset(self) -> None:
        """Start a new session: a ``"running"`` maximum goes back to ``w`` at the ready posture."""
        if self.config.w_max_source == "running":
            ready = self.kinematics.ready_posture()
            self.w_max = {arm: self.kinematics.manipulability(ready, arm) for arm in ARMS}

    def update(self, q: np.ndarray) -> ManipulabilityReading:
        """Evaluate the alert at joint positions ``q`` (14,) [rad]; ``"running"`` also raises ``w_max``."""
        w = {arm: self.kinematics.manipulability(q, arm) for arm in ARMS}
        if self.config.w_max_source == "running":
            for arm in ARMS:
                self.w_max[arm] = max(self.w_max[arm], w[arm])
        w_max = dict(self.w_max)
        ratio = {arm: w[arm] / w_max[arm] if w_max[arm] > 0.0 else 0.0 for arm in ARMS}
        alert = {arm: bool(w[arm] < self.config.lambda_w * w_max[arm]) for arm in ARMS}
        return ManipulabilityReading(w=w, w_max=w_max, ratio=ratio, alert=alert)
