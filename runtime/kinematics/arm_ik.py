"""Levenberg-Marquardt IK of one 7-joint arm's TCP on SE(3), within joint limits.

Used by :meth:`vitac.runtime.kinematics.yumi_kinematics.YumiKinematics.solve_ik` (one call
per targeted arm; the YuMi arms are decoupled). The error is the twist ``e = log6(T_tcp^-1 T_target)``
in the TCP frame; each iteration takes

    dq = J_e^T (J_e J_e^T + lambda I)^-1 e,   J_e = Jlog6(T_target^-1 T_tcp) J_tcp^local,
    lambda = damping + error_damping * ||e||^2                          (Sugihara 2011)

adds, on the first iteration, ``(I - J_e^T (J_e J_e^T + lambda I)^-1 J_e) z`` with
``z = clip(posture_gain (q_rest - q), +-posture_step_rad)`` (a pull towards the rest posture
in the task's null space, so the redundant elbow DoF does not drift towards the limits over
long warm-started motions; later iterations remove the small task error its curvature
causes), bounds ``|dq|`` by ``max_step_rad``, and honours the joint limits by freezing the
joints whose step would leave them (their Jacobian columns are removed and the step
recomputed), then clamping. It stops when the position error is below
``position_tolerance_m`` and the rotation error below ``rotation_tolerance_rad`` (success),
after ``max_iterations``, or after ``stall_iterations`` iterations in a row that reduce
``||e||^2`` by less than ``stall_ratio`` of it (an unreachable target: the best iterate and
its residual come back with success False; never an exception).
"""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:  # pragma: no cover
    from vitac.runtime.kinematics.config import KinematicsConfig

try:  # Eigen's Cholesky through eigenpy (a dependency of Pinocchio's bindings): ~3x faster than numpy at 6x6
    from eigenpy import LLT as _LLT

    def _solve_spd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``a^-1 b`` for a symmetric positive definite ``a``."""
        return _LLT(a).solve(b)
except ImportError:  # pragma: no cover
    _solve_spd = np.linalg.solve

__all__ = ["ArmChain", "ArmIKSolution", "solve_arm_ik"]


class ArmChain:
    """One arm as a reduced 7-joint Pinocchio model with its reusable data and TCP frame.

    Attributes:
        model, data: the reduced model (other joints locked) and its ``Data`` (reused).
        frame_id: the TCP frame in ``model``.
        index: (7,) position in the (14,) joint vector of each entry of the reduced ``q``.
        lower, upper: (7,) limits the IK keeps to [rad], in reduced ``q`` order.
        rest: (7,) null-space posture target [rad] (the ready posture), reduced ``q`` order.
    """

    def __init__(self, model: pin.Model, frame_id: int, index: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        self.model, self.data, self.frame_id = model, model.createData(), frame_id
        self.index = index
        self.lower, self.upper = lower, upper
        self.rest = np.minimum(np.maximum(np.zeros(7), lower), upper)


@dataclasses.dataclass(frozen=True)
class ArmIKSolution:
    """One arm's IK outcome: ``q`` (7,) [rad] in reduced order, errors [m] and [rad], iterations."""

    q: np.ndarray
    success: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int


def _lm_step(jac: np.ndarray, e: np.ndarray, damping: float, z: np.ndarray | None) -> np.ndarray:
    """``J^T (J J^T + damping I)^-1 e``, plus ``(I - J^T (J J^T + damping I)^-1 J) z`` when ``z`` is given."""
    a = jac @ jac.T
    a.flat[::7] += damping
    if z is None:
        return jac.T @ _solve_spd(a, e)
    return z + jac.T @ _solve_spd(a, e - jac @ z)          # one solve for both terms


def solve_arm_ik(chain: ArmChain, target: pin.SE3, q0: np.ndarray, settings: "KinematicsConfig") -> ArmIKSolution:
    """Drive ``chain``'s TCP to ``target`` (world frame) from ``q0`` (7,) [rad] (module docstring).

    ``settings`` supplies the tolerances, damping, step bounds and posture pull (the IK fields
    of :class:`~vitac.runtime.kinematics.config.KinematicsConfig`). Not thread-safe:
    ``chain.data`` is reused, the caller holds the lock.
    """
    c = settings
    model, data, fid, lo, up = chain.model, chain.data, chain.frame_id, chain.lower, chain.upper
    tol_p2, tol_r2 = c.position_tolerance_m ** 2, c.rotation_tolerance_rad ** 2
    q = np.minimum(np.maximum(q0, lo), up)
    best_q, best_e2, best_p2, best_r2 = q, np.inf, np.inf, np.inf
    stalled, it = 0, 0
    while True:
        pin.computeJointJacobians(model, data, q)
        t_err = pin.updateFramePlacement(model, data, fid).actInv(target)    # T_tcp^-1 T_target
        e = pin.log6(t_err).vector
        p = t_err.translation
        p2, r2, e2 = float(p @ p), float(e[3:] @ e[3:]), float(e @ e)
        stalled = 0 if e2 < best_e2 * (1.0 - c.stall_ratio) else stalled + 1
        if e2 < best_e2:
            best_q, best_e2, best_p2, best_r2 = q, e2, p2, r2
        if p2 <= tol_p2 and r2 <= tol_r2:
            return ArmIKSolution(q, True, float(np.sqrt(p2)), float(np.sqrt(r2)), it)
        if it >= c.max_iterations or stalled >= c.stall_iterations:
            return ArmIKSolution(best_q, False, float(np.sqrt(best_p2)), float(np.sqrt(best_r2)), it)
        it += 1
        jac = pin.Jlog6(t_err.inverse()) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        damping = c.damping + c.error_damping * e2
        z = None
        if it == 1 and c.posture_gain > 0.0:                   # posture pull on the first iteration only
            z = np.minimum(np.maximum(c.posture_gain * (chain.rest - q), -c.posture_step_rad), c.posture_step_rad)
        dq = _lm_step(jac, e, damping, z)
        out = (q + dq < lo) | (q + dq > up)
        if out.any():                                          # freeze joints pushed past a limit, re-solve
            jac[:, out] = 0.0
            if z is not None:
                z[out] = 0.0
            dq = _lm_step(jac, e, damping, z)
            dq[out] = 0.0
        peak = np.abs(dq).max()
        if peak > c.max_step_rad:
            dq *= c.max_step_rad / peak
        q = np.minimum(np.maximum(q + dq, lo), up)
