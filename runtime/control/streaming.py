"""Jerk-limited joint streaming with Ruckig at the servo rate (DESIGN.md "Runtime loop").

At every policy step (30 Hz) the controller hands a joint target and a velocity
feed-forward (from the next actions of the chunk) with the time until the next policy
step; at every servo tick (250 Hz for ABB EGM) :meth:`JointStreamer.update` returns the next
position/velocity on a time-synchronised, jerk-limited trajectory from the current
state to that target. Because the target carries a velocity, the arm passes through the
30 Hz waypoints instead of stopping at each.

Two guards make the stream safe when the targets stop coming: once a target's arrival
time has passed by more than ``hold_after_s`` the streamer decelerates to rest (Ruckig's
velocity interface, target velocity 0) rather than extrapolating the feed-forward, and
:meth:`stop` does the same on request (the controlled stop; the grasp is untouched).

Two more make every *tick* safe, not only the waypoints
(:mod:`~vitac.runtime.control.stream_guard`): the joint range (a feed-forward toward a
limit is bounded by what can brake before it, and a command outside the limits is clipped
onto them) and, given a ``tcp_guard`` spec, the TCP speed caps of both arms (a tick whose
TCP would move faster has its joint step scaled down); Ruckig continues from the guarded
command. :attr:`JointStreamer.stats` counts what they did.
"""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np
import ruckig

from vitac.runtime.control.stream_guard import GuardStats, TcpSpeedGuard, braking_distance, max_velocity_within, tcp_guard_spec
from vitac.runtime.errors import ControllerError, InputError, describe_array

if TYPE_CHECKING:  # the servo process's child imports this module: keep it light
    from vitac.runtime.control.config import ControllerConfig
    from vitac.runtime.kinematics import YumiKinematics

__all__ = ["StreamSample", "StreamState", "JointStreamer", "finite_vector", "streamer_limits"]


def finite_vector(name: str, x, n: int) -> np.ndarray:
    """``x`` as a float (n,) array; InputError naming ``name`` unless finite and of that shape."""
    x = np.asarray(x, dtype=float)
    if x.shape != (n,) or not np.all(np.isfinite(x)):
        raise InputError(name, f"finite ({n},)", describe_array(x))
    return x


@dataclasses.dataclass(frozen=True)
class StreamSample:
    """One servo tick of the stream.

    Attributes:
        position: (n,) [rad].
        velocity: (n,) [rad/s].
        acceleration: (n,) [rad/s^2].
        moving: False once the stream is at rest on its target (or stopped).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    moving: bool


class StreamState:
    """The read side both streamers share (in-process :class:`JointStreamer` and
    :class:`~vitac.runtime.control.servo_process.ServoProcess`): the last streamed command."""

    _position: np.ndarray
    _velocity: np.ndarray
    _stopping: bool

    @property
    def position(self) -> np.ndarray:
        """The last streamed position (n,) [rad]."""
        return self._position.copy()

    @property
    def velocity(self) -> np.ndarray:
        """The last streamed velocity (n,) [rad/s]."""
        return self._velocity.copy()

    @property
    def stopping(self) -> bool:
        """True while decelerating to rest (after ``stop`` or a missed target)."""
        return self._stopping


class JointStreamer(StreamState):
    """Ruckig online trajectory generation toward the latest joint target.

    Args:
        period: servo period in [s].
        max_velocity: (n,) joint speed limits in [rad/s].
        max_acceleration: (n,) in [rad/s^2].
        max_jerk: (n,) in [rad/s^3].
        lower: (n,) joint lower limits in [rad]; targets are clipped inside.
        upper: (n,) joint upper limits in [rad].
        hold_after_s: time past a target's arrival after which the stream decelerates to
            rest instead of extrapolating its feed-forward velocity [s].
        tcp_guard: a :func:`~vitac.runtime.control.stream_guard.tcp_guard_spec` (TCP speed
            caps and the kinematics; the 14 joints of both arms): every tick's joint step is
            scaled so both TCPs stay under the caps; None = no Cartesian guard.
    """

    def __init__(self, period: float, max_velocity: np.ndarray, max_acceleration: np.ndarray,
                 max_jerk: np.ndarray, lower: np.ndarray, upper: np.ndarray, hold_after_s: float = 0.02,
                 tcp_guard: dict[str, Any] | None = None):
        vmax = np.asarray(max_velocity, dtype=float)
        self.n = int(vmax.size)
        arrays = {"max_velocity": vmax, "max_acceleration": np.broadcast_to(max_acceleration, (self.n,)),
                  "max_jerk": np.broadcast_to(max_jerk, (self.n,)), "lower": np.broadcast_to(lower, (self.n,)),
                  "upper": np.broadcast_to(upper, (self.n,))}
        for name, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise InputError(name, f"finite ({self.n},)", describe_array(a))
            if name.startswith("max") and np.any(a <= 0):
                raise InputError(name, "positive limits", str(a))
        if not period > 0:
            raise InputError("period", "a positive servo period [s]", repr(period))
        self.period = float(period)
        self.max_velocity = vmax.copy()
        self.lower, self.upper = np.array(arrays["lower"], float), np.array(arrays["upper"], float)
        self.hold_after_s = float(hold_after_s)
        self.max_acceleration = np.array(arrays["max_acceleration"], float)
        self.max_jerk = np.array(arrays["max_jerk"], float)
        self.tcp_guard = None if tcp_guard is None else TcpSpeedGuard(tcp_guard, self.period)
        if self.tcp_guard is not None and self.n != 14:
            raise InputError("tcp_guard", "a streamer of the 14 YuMi joints", f"{self.n} joints")
        #: what the per-tick guards did over this streamer's life.
        self.stats = GuardStats()
        self._otg = ruckig.Ruckig(self.n, self.period)
        self._inp = ruckig.InputParameter(self.n)
        self._out = ruckig.OutputParameter(self.n)
        self._inp.max_velocity = list(vmax)
        self._inp.max_acceleration = list(arrays["max_acceleration"])
        self._inp.max_jerk = list(arrays["max_jerk"])
        self._time_to_target = 0.0
        self._stopping = True
        self.reset(np.clip(np.zeros(self.n), self.lower, self.upper))

    def reset(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start from ``position`` (n,) [rad] (the measured state), at rest unless ``velocity``."""
        p = self._vector("position", position)
        v = np.zeros(self.n) if velocity is None else self._vector("velocity", velocity)
        self._inp.current_position, self._inp.current_velocity = list(p), list(v)
        self._inp.current_acceleration = [0.0] * self.n
        self._inp.control_interface = ruckig.ControlInterface.Velocity
        self._inp.target_velocity = [0.0] * self.n
        self._inp.target_acceleration = [0.0] * self.n
        self._inp.target_position = list(p)
        self._position, self._velocity, self._acceleration = p.copy(), v.copy(), np.zeros(self.n)
        self._stopping = True
        self._time_to_target = 0.0
        self._otg.reset()
        if self.tcp_guard is not None:
            self.tcp_guard.reset(p)

    def _vector(self, name: str, x: np.ndarray) -> np.ndarray:
        return finite_vector(name, x, self.n)

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None,
                   arrival_s: float = 0.0) -> np.ndarray:
        """Stream toward ``position`` (n,) [rad], passing it with ``velocity`` [rad/s].

        Args:
            position: joint target; clipped inside ``[lower, upper]``.
            velocity: feed-forward velocity at the target; clipped to 95 % of the limits and,
                toward a joint limit, to the speed that can still brake (jerk-limited) before
                it after ``hold_after_s`` of coasting (:func:`~vitac.runtime.control.stream_guard.max_velocity_within`).
            arrival_s: earliest arrival time from now [s] (Ruckig's minimum duration), normally
                the time until the next policy step.

        Returns:
            The target actually used (after clipping).
        """
        p = np.clip(self._vector("position", position), self.lower, self.upper)
        v = np.zeros(self.n) if velocity is None else self._vector("velocity", velocity)
        v = np.clip(v, -0.95 * self.max_velocity, 0.95 * self.max_velocity)
        room = np.where(v > 0.0, self.upper - p, p - self.lower)  # [rad] to the limit ahead
        v_brake = max_velocity_within(room, self.max_acceleration, self.max_jerk,
                                      coast_s=self.hold_after_s + 2.0 * self.period)
        v = np.sign(v) * np.minimum(np.abs(v), v_brake)
        v = self._without_windup(p, v, float(arrival_s))
        self._inp.control_interface = ruckig.ControlInterface.Position
        self._inp.target_position = list(p)
        self._inp.target_velocity = list(v)
        self._inp.target_acceleration = [0.0] * self.n
        self._inp.minimum_duration = max(0.0, float(arrival_s))
        self._time_to_target = max(0.0, float(arrival_s))
        self._stopping = False
        return p

    def _without_windup(self, p: np.ndarray, v: np.ndarray, arrival_s: float) -> np.ndarray:
        """The feed-forward a joint can reach at ``p`` without first moving away from it.

        Asking Ruckig to arrive at ``p`` [rad] with velocity ``v`` [rad/s] when the
        displacement ``d = p - p0`` is too short to reach that speed under the jerk and
        acceleration limits makes it *wind up*: back away first to gain room, then run at the
        target. Measured on the simulator before this bound: from rest, the first waypoints of
        a 2 m/s TCP request (clamped to 0.4 m/s) asked 1.2 rad/s of the right shoulder 0.04 rad
        ahead, and the stream backed the gripper 29 mm the wrong way, into the holding arm's
        forearm. Per joint the arrival speed along ``d`` is bounded by what the joint reaches
        over ``|d|`` (the time reverse of :func:`~vitac.runtime.control.stream_guard.braking_distance`,
        crediting the speed it already has along ``d``, debiting the braking of a speed
        against it), times 0.9; a feed-forward against ``d`` is dropped. In steady motion the
        bound is above the waypoints' own speed, so passing through waypoints is kept.
        """
        if arrival_s <= 0.0:
            return v
        d = p - self._position
        direction = np.sign(d)
        v0_along = direction * self._velocity
        credit = np.where(v0_along >= 0.0, braking_distance(v0_along, self.max_acceleration, self.max_jerk),
                          -braking_distance(v0_along, self.max_acceleration, self.max_jerk))
        room = np.maximum(np.abs(d) + credit, 0.0)
        reachable = 0.9 * max_velocity_within(room, self.max_acceleration, self.max_jerk)
        along = direction * v  # > 0: the feed-forward points the way the joint must go
        return direction * np.minimum(np.maximum(along, 0.0), reachable)

    def stop(self) -> None:
        """Decelerate to rest, jerk-limited (the controlled stop); idempotent."""
        if self._stopping:
            return
        self._inp.control_interface = ruckig.ControlInterface.Velocity
        self._inp.target_velocity = [0.0] * self.n
        self._inp.target_acceleration = [0.0] * self.n
        self._inp.minimum_duration = None
        self._stopping = True

    def update(self) -> StreamSample:
        """Advance one servo period and return the new command (after the per-tick guards).

        Raises:
            ControllerError: Ruckig rejected the input (a bug or an impossible limit set).
        """
        if not self._stopping:
            self._time_to_target -= self.period
            if self._time_to_target < -self.hold_after_s and np.any(np.asarray(self._inp.target_velocity) != 0.0):
                self.stop()  # the next target is late: do not extrapolate the feed-forward
        result = self._otg.update(self._inp, self._out)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise ControllerError(f"Ruckig failed with {result} (target {self._inp.target_position})")
        self._out.pass_to_input(self._inp)
        p = np.array(self._out.new_position, dtype=float)
        v = np.array(self._out.new_velocity, dtype=float)
        a = np.array(self._out.new_acceleration, dtype=float)
        if self._guard(p, v, a):  # Ruckig continues from what is sent
            self._inp.current_position, self._inp.current_velocity = list(p), list(v)
            self._inp.current_acceleration = list(a)
            if self._inp.control_interface == ruckig.ControlInterface.Position:
                self._inp.minimum_duration = max(0.0, self._time_to_target)
        self._position, self._velocity, self._acceleration = p, v, a
        moving = bool(np.any(np.abs(self._velocity) > 1e-6)) or result == ruckig.Result.Working
        return StreamSample(self._position.copy(), self._velocity.copy(), self._acceleration.copy(), moving)

    def _guard(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> bool:
        """The joint range, then the TCP speed caps, on one sample (in place); True if it changed."""
        self.stats.ticks += 1
        out = (p < self.lower) | (p > self.upper)
        changed = bool(np.any(out))
        if changed:  # onto the limit, at rest there
            np.clip(p, self.lower, self.upper, out=p)
            v[out], a[out] = 0.0, 0.0
            self.stats.limit_clipped_ticks += 1
        if self.tcp_guard is not None:  # a convex combination of two in-range commands stays in range
            scaled, requested, streamed = self.tcp_guard.apply(self._position, p, v, a)
            self.stats.speed_scaled_ticks += int(scaled)
            self.stats.max_requested_tcp_speed_mps = max(self.stats.max_requested_tcp_speed_mps, requested)
            self.stats.max_streamed_tcp_speed_mps = max(self.stats.max_streamed_tcp_speed_mps, streamed)
            changed = changed or scaled
        return changed

    @property
    def at_rest(self) -> bool:
        """True when the streamed velocity and acceleration are (numerically) zero."""
        return bool(np.all(np.abs(self._velocity) < 1e-6) and np.all(np.abs(self._acceleration) < 1e-4))


def streamer_limits(kinematics: "YumiKinematics", config: "ControllerConfig") -> dict[str, Any]:
    """The streamer's limits (keyword arguments of :class:`JointStreamer` and the servo process):
    the robot description's joint speeds scaled by ``velocity_scale``, the config's
    acceleration and jerk, the joint limits less ``joint_limit_margin_rad``, and the TCP
    guard's spec (``max_tcp_speed_mps`` and ``max_tcp_angular_speed_radps``, every tick)."""
    margin = config.joint_limit_margin_rad
    return {"period": config.servo_period_s, "max_velocity": kinematics.velocity_limit * config.velocity_scale,
            "max_acceleration": config.max_joint_acceleration_radps2, "max_jerk": config.max_joint_jerk_radps3,
            "lower": kinematics.lower + margin, "upper": kinematics.upper - margin,
            "tcp_guard": tcp_guard_spec(kinematics, config.max_tcp_speed_mps, config.max_tcp_angular_speed_radps)}
