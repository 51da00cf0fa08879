"""One policy action to joint targets: speed clamp, quaternion fix, IK, limits, residual, feed-forward.

Per policy step (30 Hz, DESIGN.md "Runtime loop"; paper section V-A, "the output EE poses
are converted to joint angles before being executed"):

1. refuse non-finite actions (a fault, never a guess);
2. ``cartesian`` space: renormalise both quaternions onto ``qw >= 0``, clamp each arm's
   step from its previous command so the TCP moves at most ``max_tcp_speed_mps`` (0.4 m/s) and
   turns at most ``max_tcp_angular_speed_radps``; optionally hold the holding arm still and
   raise TCP targets below ``min_tcp_height_m`` onto that floor (counted); check
   the workspace box; solve IK warm-started from the previous joint target (one step away
   from the current state), joint limits respected, and check the residual;
   ``joint`` space: clip into the joint limits and scale the joint step so the TCP speed
   limit holds;
   both: check the joint target's capsule clearances (arm vs arm, body, table;
   :mod:`vitac.runtime.kinematics.collision`) against ``collision_margin_m`` — a fault
   naming the pair, never a streamed collision;
3. velocity feed-forward from the chunk: the (clamped) step to the *next* action as a
   Cartesian twist ``[v; w]`` mapped through the damped pseudo-inverse of the arm Jacobian,
   ``dq = J^T (J J^T + mu^2 I)^-1 [v; w]``, so Ruckig passes through the waypoint at speed.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.control.speed_clamp import clamp_pose_step
from vitac.runtime.control.states import ControllerFault, Fault, FaultKind
from vitac.runtime.errors import InputError
from vitac.runtime.kinematics.collision import CollisionModel, CollisionReport
from vitac.runtime.spaces import ARMS
from vitac.runtime.transforms import canonical_quaternion, pose_to_matrix, rotation_vector_between

__all__ = ["JointTarget", "ActionToJoints"]


@dataclasses.dataclass(frozen=True)
class JointTarget:
    """The joint command of one policy step.

    Attributes:
        q: (14,) joint target [rad].
        velocity: (14,) feed-forward at the target [rad/s].
        ee_pose: (14,) commanded TCP poses after clamping (spaces layout).
        gripper: (2,) commanded openings [m].
        tcp_speed_mps: requested speed of the fastest moving TCP before clamping [m/s].
        clamped: whether the speed clamp shortened the step.
        ik_position_error_m: IK residual [m] (0 in joint space).
        ik_rotation_error_rad: IK residual [rad].
    """

    q: np.ndarray
    velocity: np.ndarray
    ee_pose: np.ndarray
    gripper: np.ndarray
    tcp_speed_mps: float
    clamped: bool
    ik_position_error_m: float = 0.0
    ik_rotation_error_rad: float = 0.0


def _fault(kind: FaultKind, message: str, **data) -> ControllerFault:
    return ControllerFault(Fault(kind, message, data=data))


class ActionToJoints:
    """Maps policy actions to joint targets for one run.

    Args:
        kinematics: a :class:`~vitac.runtime.kinematics.YumiKinematics`.
        state_space: ``cartesian`` or ``joint``.
        dt: policy period [s].
        config: the controller settings (limits, tolerances, hold arm).
    """

    def __init__(self, kinematics, state_space: str, dt: float, config: ControllerConfig):
        if state_space not in ("cartesian", "joint"):
            raise InputError("state_space", "'cartesian' or 'joint'", repr(state_space))
        self.kin, self.state_space, self.dt, self.config = kinematics, state_space, float(dt), config
        margin = config.joint_limit_margin_rad
        self.lower = np.asarray(kinematics.lower, float) + margin
        self.upper = np.asarray(kinematics.upper, float) - margin
        self._prev_pose: np.ndarray | None = None
        self._prev_q: np.ndarray | None = None
        self._hold_q: np.ndarray | None = None
        self._hold_pose: np.ndarray | None = None
        #: policy steps whose TCP targets the separation guard pushed apart.
        self.separation_clamps = 0
        #: executed TCP targets raised onto ``min_tcp_height_m`` since construction.
        self.floor_clamps = 0
        #: the capsule model checking every target (None when ``collision_margin_m`` is None).
        self.collision: CollisionModel | None = (
            CollisionModel(kinematics, table_z_m=config.table_z_m) if config.collision_margin_m is not None else None)
        #: the smallest clearance of the targets of this run (None before one is checked).
        self.min_clearance: CollisionReport | None = None
        #: with ``start_anchor_s``: measured minus first-action TCP positions (14,) [m] (None before it).
        self.start_offset: np.ndarray | None = None
        self._anchor_steps = 0

    def reset(self, q_measured: np.ndarray, gripper: np.ndarray) -> None:
        """Start of a run: the previous command is the measured state (the holding arm holds it)."""
        q = np.asarray(q_measured, dtype=float).copy()
        self._prev_q, self._hold_q = q.copy(), q.copy()
        self._prev_pose = self.kin.ee_pose(q)
        self._hold_pose = self._prev_pose.copy()
        self._gripper0 = np.asarray(gripper, dtype=float).copy()
        self.min_clearance = None
        self.start_offset, self._anchor_steps = None, 0

    @property
    def previous_q(self) -> np.ndarray:
        return self._prev_q.copy()

    # ------------------------------------------------------------------ checks
    def _check_action(self, action: np.ndarray, name: str) -> np.ndarray:
        a = np.asarray(action, dtype=float)
        if a.shape != (16,):
            raise _fault(FaultKind.NON_FINITE_OUTPUT, f"{name} has shape {a.shape}, expected (16,)")
        if not np.all(np.isfinite(a)):
            bad = [int(i) for i in np.flatnonzero(~np.isfinite(a))]
            raise _fault(FaultKind.NON_FINITE_OUTPUT, f"{name} has non-finite elements at {bad}", indices=bad)
        if self.state_space == "cartesian":
            for arm, off in (("left", 3), ("right", 10)):
                if np.linalg.norm(a[off:off + 4]) < 1e-6:
                    raise _fault(FaultKind.NON_FINITE_OUTPUT, f"{name}: {arm} quaternion has zero norm")
        return a

    def _check_workspace(self, ee_pose: np.ndarray) -> None:
        lo, hi = np.array(self.config.workspace_min_m), np.array(self.config.workspace_max_m)
        for i, arm in enumerate(ARMS):
            p = ee_pose[7 * i:7 * i + 3]
            if np.any(p < lo) or np.any(p > hi):
                raise _fault(FaultKind.WORKSPACE_LIMIT,
                             f"{arm} TCP target {np.round(p, 4).tolist()} m is outside the workspace box "
                             f"{list(self.config.workspace_min_m)}..{list(self.config.workspace_max_m)} m",
                             arm=arm, position=p.tolist())

    def _check_collision(self, q: np.ndarray) -> None:
        """Fault ``collision`` when a capsule pair of the target ``q`` (14,) [rad] is closer than the margin."""
        if self.collision is None:
            return
        r = self.collision.check(q)
        if self.min_clearance is None or r.distance_m < self.min_clearance.distance_m:
            self.min_clearance = r
        margin = self.config.collision_margin_m
        if r.distance_m < margin:
            a, b = r.pair
            raise _fault(FaultKind.COLLISION,
                         f"joint target would bring {a} and {b} {r.distance_m * 1e3:.1f} mm apart "
                         f"(capsule clearance; margin {margin * 1e3:.1f} mm)",
                         pair=[a, b], distance_m=r.distance_m, margin_m=margin)

    # ------------------------------------------------------------------ mapping
    def _clamped_poses(self, target: np.ndarray, previous: np.ndarray,
                       count: bool = True) -> tuple[np.ndarray, float, bool]:
        """Speed-clamped, separated, floored TCP targets; ``count``: add to the guards' counters
        (False for the chunk's next step, which only shapes the feed-forward)."""
        out = previous.copy()
        speed, clamped = 0.0, False
        for i, arm in enumerate(ARMS):
            sl = slice(7 * i, 7 * i + 7)
            if self.config.hold_arm == arm:
                out[sl] = self._hold_pose[sl]
                continue
            r = clamp_pose_step(previous[sl], target[sl], self.dt, self.config.max_tcp_speed_mps,
                                self.config.max_tcp_angular_speed_radps)
            out[sl] = r.pose
            speed, clamped = max(speed, r.speed), clamped or r.clamped
        separated = self._keep_separation(out, previous)
        floored = self._keep_floor(out)
        if count:
            self.separation_clamps += int(separated)
            self.floor_clamps += floored
        return out, speed, clamped

    def _keep_floor(self, pose: np.ndarray) -> int:
        """Table floor: raise TCP targets below ``min_tcp_height_m`` (base ``z``) onto it, in place;
        returns how many were raised.

        A policy that learnt to slide along the floor its demonstrator kept (the MuJoCo rods:
        21 mm, fingertips 6 mm above the table) lands a millimetre either side of it; below,
        the capsule check would fault the whole trace. The raised target is still checked.
        """
        floor = self.config.min_tcp_height_m
        raised = 0
        for i, arm in enumerate(ARMS):
            if floor is not None and self.config.hold_arm != arm and pose[7 * i + 2] < floor:
                pose[7 * i + 2] = floor
                raised += 1
        return raised

    def _keep_separation(self, pose: np.ndarray, previous: np.ndarray) -> bool:
        """Self-collision guard: push TCP targets closer than ``min_tcp_separation_m`` apart.

        The targets move along the line between the two TCPs (each by half the shortfall, or
        the free arm by all of it when the other is held) so that
        ``||p_right - p_left|| = d_min``; orientations are kept. Modifies ``pose`` in place;
        returns whether it moved them.
        """
        d_min = self.config.min_tcp_separation_m
        if d_min is None:
            return False
        d = pose[7:10] - pose[0:3]
        n = float(np.linalg.norm(d))
        if n >= d_min:
            return False
        if n < 1e-9:  # coincident targets: separate along the previous command's direction
            d = previous[7:10] - previous[0:3]
            n = float(np.linalg.norm(d))
            if n < 1e-9:
                d, n = np.array([0.0, -1.0, 0.0]), 1.0
            u = d / n
            n = 0.0
        else:
            u = d / n
        short = d_min - n
        share = {"left": 0.5, "right": 0.5}
        if self.config.hold_arm is not None:
            share = {arm: (0.0 if arm == self.config.hold_arm else 1.0) for arm in ARMS}
        pose[0:3] -= u * short * share["left"]
        pose[7:10] += u * short * share["right"]
        return True

    def _anchored(self, target: np.ndarray, ahead: int = 0) -> np.ndarray:
        """``start_anchor_s``: TCP targets (14,) shifted by the start offset, fading linearly to zero.

        The offset is fixed by the run's first action (measured minus commanded TCP positions),
        its weight is ``max(0, 1 - n dt / start_anchor_s)`` at the ``n``-th mapped action
        (``ahead`` steps further for the chunk's next action). Orientations are not shifted.
        """
        span = self.config.start_anchor_s
        if span is None:
            return target
        if self.start_offset is None:
            self.start_offset = np.zeros(14)
            for off in (0, 7):
                self.start_offset[off:off + 3] = self._prev_pose[off:off + 3] - target[off:off + 3]
        weight = max(0.0, 1.0 - (self._anchor_steps + ahead) * self.dt / span)
        return target + self.start_offset * weight

    def _feed_forward(self, q: np.ndarray, pose: np.ndarray, next_pose: np.ndarray | None) -> np.ndarray:
        dq = np.zeros(14)
        if next_pose is None:
            return dq
        mu2 = 1e-4
        for i, arm in enumerate(ARMS):
            if self.config.hold_arm == arm:
                continue
            sl = slice(7 * i, 7 * i + 7)
            v = (next_pose[sl][:3] - pose[sl][:3]) / self.dt
            w = rotation_vector_between(pose[sl][3:], next_pose[sl][3:]) / self.dt
            jac = self.kin.jacobian(q, arm)
            twist = np.concatenate([v, w])
            dq[self.kin.arm_slice(arm)] = jac.T @ np.linalg.solve(jac @ jac.T + mu2 * np.eye(6), twist)
        return dq

    def map(self, action: np.ndarray, next_action: np.ndarray | None = None) -> JointTarget:
        """Joint target and feed-forward for ``action`` (16,) and the chunk's ``next_action``.

        Raises:
            ControllerFault: non-finite action (``non_finite_output``), TCP target outside the
                workspace (``workspace_limit``), IK failed or residual too large (``ik_failure``),
                the solution's capsules closer than ``collision_margin_m`` (``collision``, data
                ``pair``, ``distance_m``, ``margin_m``).
        """
        a = self._check_action(action, "action")
        nxt = None if next_action is None else np.asarray(next_action, dtype=float)
        if nxt is not None and (nxt.shape != (16,) or not np.all(np.isfinite(nxt))):
            nxt = None  # the next step is checked when it is executed; no feed-forward from it
        grip = a[14:16].copy() if self.config.gripper_mode == "policy" else self._gripper0.copy()
        if self.state_space == "joint":
            return self._map_joint(a, nxt, grip)
        target = a[:14].copy()
        for off in (3, 10):
            target[off:off + 4] = canonical_quaternion(target[off:off + 4])
        target = self._anchored(target)
        pose, speed, clamped = self._clamped_poses(target, self._prev_pose)
        self._check_workspace(pose)
        targets = {arm: pose_to_matrix(pose[7 * i:7 * i + 7]) for i, arm in enumerate(ARMS)
                   if self.config.hold_arm != arm}
        q_init = self._prev_q.copy()
        if self.config.hold_arm is not None:
            sl = self.kin.arm_slice(self.config.hold_arm)
            q_init[sl] = self._hold_q[sl]
        ik = self.kin.solve_ik(targets, q_init)
        tol_p, tol_r = self.config.ik_position_tolerance_m, self.config.ik_rotation_tolerance_rad
        if not ik.success and (ik.position_error_m > tol_p or ik.rotation_error_rad > tol_r):
            raise _fault(FaultKind.IK_FAILURE,
                         f"IK did not reach the target of the {', '.join(ik.failed_arms) or 'targeted'} arm: "
                         f"residual {ik.position_error_m * 1e3:.1f} mm / {np.degrees(ik.rotation_error_rad):.2f} deg "
                         f"(tolerance {tol_p * 1e3:.1f} mm / {np.degrees(tol_r):.2f} deg)",
                         position_error_m=ik.position_error_m, rotation_error_rad=ik.rotation_error_rad,
                         arms=list(ik.failed_arms))
        q = np.clip(ik.q, self.lower, self.upper)
        self._check_collision(q)
        next_pose = None
        if nxt is not None:
            nt = nxt[:14].copy()
            try:
                for off in (3, 10):
                    nt[off:off + 4] = canonical_quaternion(nt[off:off + 4])
                next_pose, _, _ = self._clamped_poses(self._anchored(nt, ahead=1), pose, count=False)
            except InputError:
                next_pose = None
        dq = self._feed_forward(q, pose, next_pose)
        self._prev_pose, self._prev_q = pose, q
        self._anchor_steps += 1
        return JointTarget(q=q, velocity=dq, ee_pose=pose, gripper=grip, tcp_speed_mps=speed, clamped=clamped,
                           ik_position_error_m=ik.position_error_m, ik_rotation_error_rad=ik.rotation_error_rad)

    def _map_joint(self, a: np.ndarray, nxt: np.ndarray | None, grip: np.ndarray) -> JointTarget:
        q_t = np.clip(a[:14], self.lower, self.upper)
        if self.config.hold_arm is not None:
            sl = self.kin.arm_slice(self.config.hold_arm)
            q_t[sl] = self._hold_q[sl]
        prev_q, prev_pose = self._prev_q, self._prev_pose
        pose = self.kin.ee_pose(q_t)
        speed = max(float(np.linalg.norm(pose[7 * i:7 * i + 3] - prev_pose[7 * i:7 * i + 3])) / self.dt
                    for i in range(2))
        clamped = speed > self.config.max_tcp_speed_mps
        if clamped:  # scale the joint step; the TCP displacement is near-linear in it, so iterate a few times
            step, scale = q_t - prev_q, self.config.max_tcp_speed_mps / speed
            for _ in range(6):
                q_t = prev_q + step * scale
                pose = self.kin.ee_pose(q_t)
                v = max(float(np.linalg.norm(pose[7 * i:7 * i + 3] - prev_pose[7 * i:7 * i + 3])) / self.dt
                        for i in range(2))
                if v <= self.config.max_tcp_speed_mps * (1 + 1e-6):
                    break
                scale *= self.config.max_tcp_speed_mps / v * 0.999
        self._check_workspace(pose)
        self._check_collision(q_t)
        dq = np.zeros(14)
        if nxt is not None:
            dq = np.clip(nxt[:14], self.lower, self.upper) - q_t
            dq = dq / self.dt
            v_next = max(float(np.linalg.norm(self.kin.ee_pose(q_t + dq * self.dt)[7 * i:7 * i + 3]
                                              - pose[7 * i:7 * i + 3])) / self.dt for i in range(2))
            if v_next > self.config.max_tcp_speed_mps:
                dq *= self.config.max_tcp_speed_mps / v_next
        self._prev_pose, self._prev_q = pose, q_t
        return JointTarget(q=q_t, velocity=dq, ee_pose=pose, gripper=grip, tcp_speed_mps=speed, clamped=clamped)

    def hold_current(self, q: np.ndarray) -> None:
        """After a stall or a stop: the next step is clamped from ``q`` (14,) [rad] (the streamed state)."""
        self._prev_q = np.asarray(q, dtype=float).copy()
        self._prev_pose = self.kin.ee_pose(self._prev_q)
