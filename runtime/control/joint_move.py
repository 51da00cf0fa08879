"""Slow, checked joint moves: to the start pose, home and park (bring-up, before and after a trace).

A move goes from the *measured* joint positions, at rest, to a goal posture. It is planned
whole before anything moves, checked at every servo tick of the plan, and the plan's
samples are what is streamed:

1. **Plan**: one time-synchronised Ruckig trajectory (every joint starts and arrives
   together, a straight line in joint space, jerk-limited), with the joint speeds limited to
   ``move_speed_fraction`` of the robot's rated ones and the controller's acceleration and
   jerk limits. Sampled at the servo period.
2. **Time-scale** to the TCP cap: the TCP speed of each arm between consecutive samples
   (forward kinematics) must stay within ``move_max_tcp_speed_mps``; otherwise the limits are
   scaled (velocity by ``f``, acceleration ``f^2``, jerk ``f^3``, the same path slower) and
   the plan redone.
3. **Check** every sample: joints inside the limits less ``joint_limit_margin_rad``, every
   capsule pair and the table at least ``collision_margin_m`` apart
   (:mod:`vitac.runtime.kinematics.collision`). A failing plan raises :class:`MoveRefused`
   naming the tick, the time, the pair and the clearance; nothing has moved.
4. **Stream** the samples (:mod:`vitac.runtime.control.move_stream`).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from vitac.runtime.errors import ControllerError, InputError

__all__ = ["MoveLimits", "JointMovePlan", "MoveRefused", "plan_joint_move"]


class MoveRefused(ControllerError):
    """A move that would break a limit or collide; nothing moved.

    Attributes:
        check: what failed (``joint_limit``, ``collision``, ``tcp_speed``, ``not_at_rest``, ``plan``).
        data: the figures (tick, time, pair, clearance ...).
    """

    def __init__(self, check: str, message: str, **data):
        self.check, self.data = check, data
        super().__init__(message)


@dataclasses.dataclass(frozen=True)
class MoveLimits:
    """What a move may do.

    Attributes:
        max_velocity: (14,) joint speed limits [rad/s] (rated speeds times the move fraction).
        max_acceleration: joint acceleration limit [rad/s^2] (scalar or (14,)).
        max_jerk: joint jerk limit [rad/s^3] (scalar or (14,)).
        lower: (14,) lowest allowed position [rad] (limits less the margin).
        upper: (14,) highest allowed position [rad].
        max_tcp_speed_mps: TCP speed cap of both arms [m/s].
        collision_margin_m: smallest allowed capsule clearance [m]; None = no collision check.
        period_s: servo period [s].
    """

    max_velocity: np.ndarray
    max_acceleration: float | np.ndarray
    max_jerk: float | np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    max_tcp_speed_mps: float
    collision_margin_m: float | None
    period_s: float


@dataclasses.dataclass(frozen=True)
class JointMovePlan:
    """A checked move, sampled at the servo period.

    Attributes:
        positions: (N, 14) joint positions [rad], the first the start, the last the goal.
        velocities: (N, 14) joint velocities [rad/s].
        period_s: sample period [s].
        max_tcp_speed_mps: the fastest TCP between samples, either arm [m/s].
        min_clearance_m: the smallest capsule clearance over the samples [m] (inf without a check).
        min_clearance_pair: the pair that has it.
        time_scale: factor the limits were slowed by to keep the TCP cap (1 = not at all).
    """

    positions: np.ndarray
    velocities: np.ndarray
    period_s: float
    max_tcp_speed_mps: float
    min_clearance_m: float
    min_clearance_pair: tuple[str, str] | None
    time_scale: float

    @property
    def duration_s(self) -> float:
        return (len(self.positions) - 1) * self.period_s


def _ruckig_samples(q0: np.ndarray, q1: np.ndarray, v: np.ndarray, a, j, period: float) -> tuple:
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    n = q0.size
    inp = InputParameter(n)
    inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity = v.tolist()
    inp.max_acceleration = np.broadcast_to(np.asarray(a, float), (n,)).tolist()
    inp.max_jerk = np.broadcast_to(np.asarray(j, float), (n,)).tolist()
    traj = Trajectory(n)
    try:
        result = Ruckig(n).calculate(inp, traj)
    except RuntimeError as exc:  # ruckig raises on a numerically degenerate profile
        raise MoveRefused("plan", f"Ruckig cannot plan the move: {str(exc).splitlines()[0]}") from None
    if result not in (Result.Working, Result.Finished):
        raise MoveRefused("plan", f"Ruckig cannot plan the move ({result})")
    steps = max(1, int(np.ceil(traj.duration / period - 1e-9)))
    pos, vel = np.empty((steps + 1, n)), np.empty((steps + 1, n))
    for i in range(steps + 1):
        p, dv, _ = traj.at_time(min(i * period, traj.duration))
        pos[i], vel[i] = p, dv
    pos[-1], vel[-1] = q1, 0.0
    return pos, vel


def _tcp_speed(kinematics, positions: np.ndarray, period: float) -> float:
    tcp = np.array([[kinematics.forward(q)[arm][:3, 3] for arm in ("left", "right")] for q in positions])
    if len(tcp) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(tcp, axis=0), axis=2).max() / period)


def plan_joint_move(kinematics, q_start: np.ndarray, q_goal: np.ndarray, limits: MoveLimits,
                    collision=None, what: str = "move") -> JointMovePlan:
    """Plan and check a rest-to-rest move (module docstring).

    Args:
        kinematics: the YuMi kinematics (forward kinematics for the TCP speeds).
        q_start: (14,) measured joint positions [rad].
        q_goal: (14,) goal posture [rad].
        limits: the move's limits.
        collision: a :class:`~vitac.runtime.kinematics.collision.CollisionModel` (None = no check).
        what: the move's name for messages (``start pose``, ``home``, ``park``).

    Raises:
        InputError: a posture is not finite (14,). MoveRefused: the goal is outside the
            limits, or a sample breaks a limit or collides (the tick and the pair named).
    """
    q0, q1 = (np.asarray(q, float) for q in (q_start, q_goal))
    for name, q in (("q_start", q0), ("q_goal", q1)):
        if q.shape != (14,) or not np.all(np.isfinite(q)):
            raise InputError(name, "finite (14,) joint positions [rad]", repr(np.asarray(q).tolist()))
    bad = np.flatnonzero((q1 < limits.lower - 1e-9) | (q1 > limits.upper + 1e-9))
    if bad.size:
        i = int(bad[0])
        raise MoveRefused("joint_limit", f"{what}: goal joint {i} at {q1[i]:.3f} rad is outside "
                          f"[{limits.lower[i]:.3f}, {limits.upper[i]:.3f}] rad (limits less the margin)", joint=i)
    scale, v = 1.0, np.asarray(limits.max_velocity, float)
    a, j = np.asarray(limits.max_acceleration, float), np.asarray(limits.max_jerk, float)
    for attempt in range(8):
        try:
            pos, vel = _ruckig_samples(q0, q1, v * scale, a * scale ** 2, j * scale ** 3, limits.period_s)
        except MoveRefused:
            if attempt == 7:
                raise
            scale *= 0.99  # a rare degenerate profile: the same move a hair slower plans
            continue
        speed = _tcp_speed(kinematics, pos, limits.period_s)
        if speed <= limits.max_tcp_speed_mps * (1.0 + 1e-6):
            break
        scale *= 0.97 * limits.max_tcp_speed_mps / speed
    else:
        raise MoveRefused("tcp_speed", f"{what}: the TCP speed stays at {speed:.3f} m/s over the cap of "
                          f"{limits.max_tcp_speed_mps:.3f} m/s after slowing the move", tcp_speed_mps=speed)
    inside = np.all((pos >= limits.lower - 1e-9) & (pos <= limits.upper + 1e-9), axis=1)
    if not inside.all():
        i = int(np.flatnonzero(~inside)[0])
        raise MoveRefused("joint_limit", f"{what}: tick {i} ({i * limits.period_s:.2f} s) leaves the joint limits",
                          tick=i)
    best, pair = float("inf"), None
    if collision is not None and limits.collision_margin_m is not None:
        for i, q in enumerate(pos):
            r = collision.check(q)
            if r.distance_m < best:
                best, pair = r.distance_m, r.pair
            if r.distance_m < limits.collision_margin_m:
                raise MoveRefused("collision", f"{what}: at tick {i} ({i * limits.period_s:.2f} s of "
                                  f"{(len(pos) - 1) * limits.period_s:.2f} s) {r.pair[0]} and {r.pair[1]} are "
                                  f"{r.distance_m * 1e3:.1f} mm apart (margin {limits.collision_margin_m * 1e3:.1f} mm)",
                                  tick=i, pair=list(r.pair), clearance_m=r.distance_m)
    return JointMovePlan(pos, vel, limits.period_s, speed, best, pair, scale)
