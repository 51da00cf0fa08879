"""YumiKinematics: TCP forward kinematics, damped least-squares IK and manipulability with Pinocchio.

The model is the project's own kinematics-only YuMi description
(``runtime/assets/yumi.urdf``, see the comment at its top) or any URDF named in
:class:`~vitac.runtime.kinematics.config.KinematicsConfig`. The robot base frame ("world") is
the URDF root link ``world`` (table surface at z = 0). Joints are mapped into Pinocchio's
``q`` by NAME: our joint vector is always :data:`~vitac.runtime.spaces.ARM_JOINT_NAMES`
(left 1, 2, 7, 3, 4, 5, 6, then right), whatever order the URDF lists them in. Joints of the
URDF that are not arm joints (fingers, a torso) are held at Pinocchio's neutral value.

TCP frames (bundled URDF): ``yumi_tcp_l`` / ``yumi_tcp_r``, 0.130 m along the gripper base z
axis (between the finger pads), x along the closing direction, z pointing from the fingertips
back towards the wrist. So a gripper pointing straight down, closing along world x, has TCP
orientation identity (``qw = 1``): the tracing orientations stay far from the ``qw = 0`` seam
where the ``qw >= 0`` convention of the policy's quaternions would flip sign (a "z out of the
tool" TCP pointing down sits exactly on that seam).

The two arms are kinematically decoupled, so each arm gets its own reduced 7-joint Pinocchio
model (the other arm locked); IK for both arms is two independent 7-DoF solves.

IK (:meth:`YumiKinematics.solve_ik`): warm-started Levenberg-Marquardt on the SE(3) log
error with a null-space pull towards the ready posture and joint limits honoured, per arm
(:mod:`vitac.runtime.kinematics.arm_ik`); it never raises for an unreachable target (success
False, the best iterate and its residual). ``restarts`` (off by default) retries a failed
arm from seeded random configurations: for one-off moves only, since a restart may land on
another IK branch, a jump no streaming controller should follow.

Reachable tracing corridor (bundled URDF, right TCP pointing down as at the ready posture,
warm-started 5 mm steps from y = +0.05 m along -y; the farthest y [m] with every step
converged, no joint step above 0.2 rad, and w >= 0.2 * 0.0492 (no manipulability alert)):

    x [m] | z [m]   0.10    0.15    0.20    0.25    0.30
    0.35            -0.55   -0.58   -0.60   -0.62   -0.63
    0.40            -0.52   -0.55   -0.58   -0.60   -0.61
    0.45            -0.49   -0.52   -0.55   -0.57   -0.58
    0.50            -0.44   -0.48   -0.51   -0.53   -0.54

so a 0.45 m trace from y = +0.05 to -0.40 fits everywhere in x 0.35-0.50, z 0.10-0.30
(the tests sweep it).

Threads: every public method takes the instance's lock (Pinocchio ``Data`` is reused
between calls), so one instance may be shared by the control loop and a status reader.
"""
from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np
import pinocchio as pin

from vitac.runtime.errors import InputError, KinematicsError, describe_array
from vitac.runtime.kinematics.arm_ik import ArmChain, solve_arm_ik
from vitac.runtime.kinematics.config import BUNDLED_URDF, READY_POSTURE, KinematicsConfig, ManipulabilityConfig
from vitac.runtime.kinematics.manipulability import ManipulabilityMonitor, yoshikawa_manipulability
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS
from vitac.runtime.transforms import matrix_to_pose, pose_to_matrix

__all__ = ["IKResult", "YumiKinematics"]

_EYE3 = np.eye(3)


@dataclasses.dataclass(frozen=True)
class IKResult:
    """The outcome of :meth:`YumiKinematics.solve_ik`.

    Attributes:
        q: (14,) joint positions [rad] in ARM_JOINT_NAMES order (within the limits, less
            ``limit_margin_rad``); arms without a target keep ``q_init``. On failure: the best iterate found.
        success: every targeted arm reached both tolerances.
        position_error_m: largest TCP position error over the targeted arms [m].
        rotation_error_rad: largest TCP rotation error over the targeted arms [rad].
        iterations: largest iteration count over the targeted arms (restarts included).
        failed_arms: the targeted arms that did not converge.
    """

    q: np.ndarray
    success: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    failed_arms: tuple[str, ...] = ()


class YumiKinematics:
    """Forward/inverse kinematics and manipulability of both YuMi arms (Pinocchio).

    Attributes:
        config: the :class:`KinematicsConfig` in force.
        urdf: the URDF file loaded.
        joint_names: == ARM_JOINT_NAMES; the order of every (14,) joint vector.
        lower, upper: (14,) joint limits [rad].
        velocity_limit: (14,) joint speed limits [rad/s].

    Raises:
        KinematicsError: the URDF cannot be parsed, lacks an arm joint or a TCP frame, or an
            arm joint is not a 1-DoF joint.
    """

    def __init__(self, config: KinematicsConfig | None = None):
        self.config = config if config is not None else KinematicsConfig()
        self.urdf = Path(self.config.urdf) if self.config.urdf is not None else BUNDLED_URDF
        try:
            full = pin.buildModelFromUrdf(str(self.urdf))
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError with its own text
            raise KinematicsError(f"cannot build a Pinocchio model from URDF {str(self.urdf)!r}: {exc}") from None
        self.joint_names: tuple[str, ...] = ARM_JOINT_NAMES
        urdf_names = [self.config.urdf_joint_names.get(n, n) for n in ARM_JOINT_NAMES]
        joint_ids = []
        for ours, theirs in zip(ARM_JOINT_NAMES, urdf_names):
            if not full.existJointName(theirs):
                raise KinematicsError(f"URDF {str(self.urdf)!r} has no joint {theirs!r} (arm joint {ours!r}); "
                                      f"its joints: {[n for n in full.names if n != 'universe']}")
            jid = full.getJointId(theirs)
            if full.joints[jid].nq != 1 or full.joints[jid].nv != 1:
                raise KinematicsError(f"arm joint {theirs!r} in {str(self.urdf)!r} must be a 1-DoF revolute or "
                                      f"prismatic joint, it has nq={full.joints[jid].nq}")
            joint_ids.append(jid)
        iq = np.array([full.joints[j].idx_q for j in joint_ids])
        self.lower = np.array(full.lowerPositionLimit[iq], dtype=float)
        self.upper = np.array(full.upperPositionLimit[iq], dtype=float)
        self.velocity_limit = np.array(full.velocityLimit[iq], dtype=float)
        self._arms: dict[str, ArmChain] = {}
        q_neutral = pin.neutral(full)
        for a, arm in enumerate(ARMS):
            frame = self.config.tcp_frames[arm]
            if not full.existFrame(frame):
                raise KinematicsError(f"URDF {str(self.urdf)!r} has no TCP frame {frame!r} for the {arm} arm")
            mine = set(joint_ids[7 * a:7 * a + 7])
            lock = [j for j in range(1, full.njoints) if j not in mine]
            reduced = pin.buildReducedModel(full, lock, q_neutral) if lock else full
            index = np.empty(7, dtype=int)
            for k, name in enumerate(urdf_names[7 * a:7 * a + 7]):
                index[reduced.joints[reduced.getJointId(name)].idx_q] = 7 * a + k
            fid = reduced.getFrameId(frame)
            if len(reduced.supports[reduced.frames[fid].parentJoint]) != 8:   # universe + the 7 arm joints
                raise KinematicsError(f"TCP frame {frame!r} of the {arm} arm in {str(self.urdf)!r} is not moved by "
                                      f"all of that arm's joints {ARM_JOINT_NAMES[7 * a:7 * a + 7]}")
            margin = self.config.limit_margin_rad
            self._arms[arm] = ArmChain(reduced, fid, index, self.lower[index] + margin, self.upper[index] - margin)
        ready = self.config.ready_posture if self.config.ready_posture is not None else READY_POSTURE
        self._ready = np.array(ready, dtype=float)
        for m in self._arms.values():
            m.rest = np.minimum(np.maximum(self._ready[m.index], m.lower), m.upper)
        self._pad = {arm: pose_to_matrix(np.array(self.config.transform_pad_to_tcp[arm])) for arm in ARMS}
        self._lock = threading.RLock()

    # ------------------------------------------------------------------ helpers
    def arm_chain(self, arm: str) -> ArmChain:
        """``arm``'s reduced Pinocchio model, data and TCP frame (for benches and tests; not locked)."""
        return self._arms[self._check_arm(arm)]

    def arm_slice(self, arm: str) -> slice:
        """The slice of ``arm``'s 7 joints in a (14,) joint vector."""
        return slice(0, 7) if self._check_arm(arm) == "left" else slice(7, 14)

    @staticmethod
    def _check_arm(arm: str) -> str:
        if arm not in ARMS:
            raise InputError("arm", f"one of {ARMS}", repr(arm))
        return arm

    @staticmethod
    def _check_q(q: np.ndarray, name: str = "q") -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (14,) or not np.all(np.isfinite(q)):
            raise InputError(name, "finite (14,) joint positions [rad] in ARM_JOINT_NAMES order", describe_array(q)
                             if q.shape != (14,) else f"non-finite values {q.tolist()}")
        return q

    def ready_posture(self) -> np.ndarray:
        """The (14,) ready posture [rad] (a fresh copy).

        Bundled default (:data:`READY_POSTURE`): both grippers point straight down (-z world)
        0.20 m above the table in front of the robot, TCP orientation identity, far from
        singularities and joint limits; ``config.ready_posture`` overrides it (do so for a
        custom URDF, for which the bundled values mean nothing).
        """
        return self._ready.copy()

    def within_limits(self, q: np.ndarray, tolerance: float = 1e-9) -> bool:
        """True when every joint of ``q`` (14,) is within ``[lower - tol, upper + tol]`` [rad]."""
        q = self._check_q(q)
        return bool(np.all(q >= self.lower - tolerance) and np.all(q <= self.upper + tolerance))

    # ------------------------------------------------------------------ forward
    def _tcp(self, arm: str, q: np.ndarray) -> pin.SE3:
        m = self._arms[arm]
        with self._lock:
            pin.forwardKinematics(m.model, m.data, q[m.index])
            return pin.updateFramePlacement(m.model, m.data, m.frame_id).copy()

    def forward(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """arm -> ``transform_tcp_to_world`` (4, 4) at joint positions ``q`` (14,) [rad].

        Raises:
            InputError: ``q`` is not a finite (14,) vector.
        """
        q = self._check_q(q)
        return {arm: self._tcp(arm, q).homogeneous.copy() for arm in ARMS}

    def ee_pose(self, q: np.ndarray) -> np.ndarray:
        """(14,) both TCP poses ``x y z qw qx qy qz`` (left then right) in the world frame (spaces layout)."""
        t = self.forward(q)
        return np.concatenate([matrix_to_pose(t[arm]) for arm in ARMS])

    def transform_pad_to_world(self, q: np.ndarray, arm: str) -> np.ndarray:
        """(4, 4) pose of ``arm``'s tactile pad frame in the world frame (paper eq. 7, ``p_t = T p_t^gripper``)."""
        self._check_arm(arm)
        q = self._check_q(q)
        return self._tcp(arm, q).homogeneous @ self._pad[arm]

    def transform_pad_to_tcp(self, arm: str) -> np.ndarray:
        """(4, 4) pose of ``arm``'s tactile pad frame in its TCP frame (from the config)."""
        return self._pad[self._check_arm(arm)].copy()

    # ------------------------------------------------------------------ Jacobian, manipulability
    def jacobian(self, q: np.ndarray, arm: str) -> np.ndarray:
        """(6, 7) TCP Jacobian of ``arm``, world-aligned (LOCAL_WORLD_ALIGNED), columns in joint order.

        Rows: linear velocity of the TCP origin [m/s per rad/s], then angular velocity [rad/s
        per rad/s], both in world axes.
        """
        self._check_arm(arm)
        q = self._check_q(q)
        m = self._arms[arm]
        with self._lock:
            j = pin.computeFrameJacobian(m.model, m.data, q[m.index], m.frame_id, pin.LOCAL_WORLD_ALIGNED)
        out = np.empty((6, 7))
        out[:, m.index - self.arm_slice(arm).start] = j
        return out

    def manipulability(self, q: np.ndarray, arm: str) -> float:
        """Yoshikawa index ``w = sqrt(det(J J^T))`` of ``arm`` at ``q`` (paper eq. 1); 0 when singular."""
        return yoshikawa_manipulability(self.jacobian(q, arm))

    def manipulability_monitor(self, config: ManipulabilityConfig | None = None) -> ManipulabilityMonitor:
        """A :class:`ManipulabilityMonitor` for this model (``config`` default: ``self.config.manipulability``)."""
        return ManipulabilityMonitor(self, config)

    # ------------------------------------------------------------------ inverse
    @staticmethod
    def _check_target(arm: str, t: np.ndarray) -> pin.SE3:
        t = np.asarray(t, dtype=float)
        name = f"targets[{arm!r}]"
        if t.shape != (4, 4) or not np.isfinite(t).all():
            raise InputError(name, "finite (4, 4) transform_tcp_to_world", describe_array(t) if t.shape != (4, 4)
                             else "non-finite values")
        r = t[:3, :3]
        (a, b, c), (d, e, f), (g, h, i) = r.tolist()
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        x, y, z, w = t[3].tolist()
        bottom = abs(x) + abs(y) + abs(z) + abs(w - 1.0)
        if abs(det - 1.0) > 1e-6 or bottom > 1e-9 or np.abs(r.T @ r - _EYE3).max() > 1e-6:
            raise InputError(name, "a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)",
                             repr(t.tolist()))
        return pin.SE3(r.copy(), t[:3, 3].copy())

    def solve_ik(self, targets: dict[str, np.ndarray], q_init: np.ndarray) -> IKResult:
        """Joint positions putting each named arm's TCP at its target, warm-started from ``q_init``.

        Args:
            targets: arm -> ``transform_tcp_to_world`` (4, 4) target; arms not named keep ``q_init``.
            q_init: (14,) start [rad] (the current or last commanded joints); the targeted
                arms' joints are clamped into the limits (less ``limit_margin_rad``) first.

        Returns:
            :class:`IKResult`; ``success`` False (not an exception) for an unreachable target.

        Raises:
            InputError: an unknown arm, a non-finite or non-rigid target, or a bad ``q_init``.
        """
        q_init = self._check_q(q_init, "q_init")
        if not isinstance(targets, dict):
            raise InputError("targets", "dict arm -> (4, 4) transform_tcp_to_world", type(targets).__name__)
        for arm in targets:
            if arm not in ARMS:
                raise InputError("targets", f"keys among {ARMS}", repr(arm))
        checked = {arm: self._check_target(arm, t) for arm, t in targets.items()}
        q = q_init.copy()
        success, p_max, r_max, it_max, failed = True, 0.0, 0.0, 0, []
        for arm, target in checked.items():
            m = self._arms[arm]
            with self._lock:
                sol = solve_arm_ik(m, target, q_init[m.index], self.config)
                its = sol.iterations
                if not sol.success and self.config.restarts:
                    rng = np.random.default_rng(self.config.restart_seed)
                    for _ in range(self.config.restarts):
                        cand = solve_arm_ik(m, target, rng.uniform(m.lower, m.upper), self.config)
                        its += cand.iterations
                        if cand.success or cand.position_error_m < sol.position_error_m:
                            sol = cand
                        if sol.success:
                            break
            q_arm, ok, p_err, r_err = sol.q, sol.success, sol.position_error_m, sol.rotation_error_rad
            q[m.index] = q_arm
            success &= ok
            p_max, r_max, it_max = max(p_max, p_err), max(r_max, r_err), max(it_max, its)
            if not ok:
                failed.append(arm)
        return IKResult(q=q, success=success, position_error_m=p_max, rotation_error_rad=r_max,
                        iterations=it_max, failed_arms=tuple(failed))

    def solve_ik_ee_pose(self, ee_pose: np.ndarray, q_init: np.ndarray, arms: tuple[str, ...] = ARMS) -> IKResult:
        """:meth:`solve_ik` for TCP poses given as an (14,) ``ee_pose`` (spaces layout) for ``arms``."""
        ee = np.asarray(ee_pose, dtype=float)
        if ee.shape != (14,) or not np.all(np.isfinite(ee)):
            raise InputError("ee_pose", "finite (14,) left pose then right pose, x y z qw qx qy qz", describe_array(ee))
        return self.solve_ik({arm: pose_to_matrix(ee[self.arm_slice(arm)]) for arm in arms}, q_init)
