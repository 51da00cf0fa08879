"""Per-tick guards of the joint stream: the TCP speed caps and the joint range (DESIGN.md "Runtime loop").

"What is sent to the robot is what is checked": the Cartesian clamp
(:mod:`~vitac.runtime.control.speed_clamp`) bounds the step between two 30 Hz waypoints, but
the 250 Hz Ruckig stream between them is jerk-limited in *joint* space only: to pass a
waypoint with its feed-forward velocity inside the policy period it overshoots in speed
(measured on the simulator: a 0.3 m/s request streamed at up to 0.56 m/s, a 2 m/s request
at 0.75 m/s, against the 0.4 m/s cap of paper section IV-B). Ruckig 0.19 (community) also
accepts ``min_position`` / ``max_position`` but does not honour them (checked: a 0.9 rad/s
feed-forward near a 2.0 rad limit streams to 2.09 rad with and without them set).

So every Ruckig sample passes two guards before it is sent
(:meth:`~vitac.runtime.control.streaming.JointStreamer.update`):

1. **joint range** — a joint outside ``[lower, upper]`` (the limits less
   ``joint_limit_margin_rad``) is clipped onto the limit with zero velocity. The stream
   rarely needs it: feed-forward velocities toward a limit are first bounded by what can
   still brake before it (:func:`max_velocity_within`).
2. **TCP speed** (:class:`TcpSpeedGuard`) — the TCP positions of both arms by forward
   kinematics of the new command and of the last one; an arm whose TCP would move faster
   than ``max_tcp_speed_mps`` (or turn faster than ``max_tcp_angular_speed_radps``) over
   the tick has its joint step scaled down, along the same joint direction, until it does
   not. The guarded command is what Ruckig continues from (its current state is re-seeded),
   so the stream stays consistent and jerk-limited from there on; every scaled tick is
   counted.

Why a per-tick guard rather than time-scaling the stream or Cartesian-aware Ruckig limits:
it checks exactly the quantity the acceptance is about (finite differences of FK of
consecutive commands) on every tick, whatever produced it — a new target, a late one, the
controlled stop, a reset — and it is the same code in the in-process streamer and in the
servo process's child. Joint-velocity limits derived from the Jacobian would have to be
conservative by the triangle inequality (slowing every motion) and still would not bound
the stream between replans exactly; time-scaling needs the whole trajectory sampled per
target and still misses the stop. The guard's cost: one FK of each arm per tick,
two or three on a scaled arm (per-arm Pinocchio FK, a few us each).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
from typing import Any

import numpy as np

from vitac.runtime.errors import InputError

__all__ = ["GuardStats", "TcpSpeedGuard", "braking_distance", "max_velocity_within", "tcp_guard_spec"]


def braking_distance(v: np.ndarray, a: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Distance to stop from speed ``|v|`` [rad/s] at zero acceleration, jerk-limited [rad].

    With acceleration limit ``a`` [rad/s^2] and jerk limit ``j`` [rad/s^3] the time-optimal
    stop has a velocity profile symmetric about its middle, so ``d = |v| T / 2`` with
    ``T = |v|/a + a/j`` when ``|v| >= a^2/j`` (the acceleration limit is reached) and
    ``T = 2 sqrt(|v|/j)`` otherwise.
    """
    v, a, j = np.abs(np.asarray(v, float)), np.asarray(a, float), np.asarray(j, float)
    full = v >= a * a / j
    t = np.where(full, v / a + a / j, 2.0 * np.sqrt(v / j))
    return 0.5 * v * t


def max_velocity_within(distance: np.ndarray, a: np.ndarray, j: np.ndarray, coast_s: float = 0.0) -> np.ndarray:
    """The largest speed [rad/s] from which the joint stops within ``distance`` [rad].

    Solves ``coast_s |v| + braking_distance(v) = distance`` (monotone in ``|v|``; bisection,
    vectorised): ``coast_s`` [s] is travel at ``v`` before the braking starts (the stream
    keeps a target's feed-forward for ``hold_after_s`` past its arrival). 0 where
    ``distance <= 0``.
    """
    d = np.maximum(np.asarray(distance, float), 0.0)
    a, j = np.broadcast_to(a, d.shape), np.broadcast_to(j, d.shape)
    lo, hi = np.zeros_like(d), np.sqrt(2.0 * a * d) + 1e-12  # braking without jerk limit is the upper bound
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        fits = coast_s * mid + braking_distance(mid, a, j) <= d
        lo, hi = np.where(fits, mid, lo), np.where(fits, hi, mid)
    return lo


def tcp_guard_spec(kinematics, max_tcp_speed_mps: float, max_tcp_angular_speed_radps: float | None) -> dict[str, Any]:
    """A picklable description of a :class:`TcpSpeedGuard` (the servo process's child builds its
    own from it): the caps and the kinematics config the parent uses."""
    return {"max_tcp_speed_mps": float(max_tcp_speed_mps),
            "max_tcp_angular_speed_radps": None if max_tcp_angular_speed_radps is None
            else float(max_tcp_angular_speed_radps),
            "kinematics": kinematics.config.model_dump(mode="json")}


@functools.lru_cache(maxsize=4)
def _kinematics(config_json: str):
    """A kinematics instance apart from the controller's (whose lock the step thread's IK holds
    for a whole solve); each guard makes its own Pinocchio ``Data`` from its arm models."""
    from vitac.runtime.kinematics import KinematicsConfig, YumiKinematics

    return YumiKinematics(KinematicsConfig(**json.loads(config_json)))


@dataclasses.dataclass
class GuardStats:
    """What the guards did over a streamer's life.

    Attributes:
        ticks: guarded ticks.
        speed_scaled_ticks: ticks whose joint step the TCP guard shortened.
        limit_clipped_ticks: ticks with a joint clipped onto its limit.
        max_requested_tcp_speed_mps: fastest TCP of a Ruckig sample before the guard [m/s].
        max_streamed_tcp_speed_mps: fastest TCP of a command after the guard [m/s].
    """

    ticks: int = 0
    speed_scaled_ticks: int = 0
    limit_clipped_ticks: int = 0
    max_requested_tcp_speed_mps: float = 0.0
    max_streamed_tcp_speed_mps: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class TcpSpeedGuard:
    """Keeps both TCPs of a streamed command under the speed caps over every servo tick.

    Args:
        spec: from :func:`tcp_guard_spec` (caps [m/s], [rad/s] or None, kinematics config).
        period: servo period [s].

    Raises:
        InputError: a cap is not positive.
    """

    def __init__(self, spec: dict[str, Any], period: float):
        self.max_speed = float(spec["max_tcp_speed_mps"])
        ang = spec.get("max_tcp_angular_speed_radps")
        self.max_angular_speed = None if ang is None else float(ang)
        if not self.max_speed > 0 or (self.max_angular_speed is not None and not self.max_angular_speed > 0):
            raise InputError("tcp_guard", "positive TCP speed caps [m/s], [rad/s]",
                             f"{self.max_speed}, {self.max_angular_speed}")
        self.period = float(period)
        import pinocchio

        self._pin = pinocchio  # imported here: the servo child imports this module before it needs it
        kin = _kinematics(json.dumps(spec["kinematics"], sort_keys=True))
        self.arms = ("left", "right")
        self.slices = {arm: kin.arm_slice(arm) for arm in self.arms}
        # each arm's reduced model with Data of this guard's own: no lock, no other user
        self._chains = {arm: (c.model, c.model.createData(), c.frame_id, c.index)
                        for arm, c in ((arm, kin.arm_chain(arm)) for arm in self.arms)}
        self._last: dict[str, tuple[np.ndarray, np.ndarray]] | None = None

    def _fk(self, arm: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``arm``'s TCP (position (3,) [m], rotation (3, 3)) in the world frame at ``q`` (14,) [rad]."""
        pin = self._pin
        model, data, frame, index = self._chains[arm]
        pin.forwardKinematics(model, data, q[index])
        t = pin.updateFramePlacement(model, data, frame)
        return t.translation.copy(), t.rotation.copy()

    def forward(self, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """arm -> its TCP (position, rotation) at ``q`` (14,) [rad]."""
        return {arm: self._fk(arm, q) for arm in self.arms}

    def reset(self, position: np.ndarray) -> None:
        """The last command is ``position`` (14,) [rad] (a reset or a re-seed from outside)."""
        self._last = self.forward(np.asarray(position, float))

    def _speed(self, arm: str, tcp: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
        """(translation [m/s], rotation [rad/s]) of ``arm``'s TCP from the last command to ``tcp``."""
        (pa, ra), (pb, rb) = self._last[arm], tcp
        d = pb - pa
        lin = math.sqrt(float(d @ d)) / self.period
        ang = 0.0
        if self.max_angular_speed is not None:  # trace(Ra^T Rb) = 1 + 2 cos(angle)
            c = (float((ra * rb).sum()) - 1.0) / 2.0
            ang = math.acos(min(1.0, max(-1.0, c))) / self.period
        return lin, ang

    def _over(self, speed: tuple[float, float]) -> float:
        """Ratio of the tick's speed to its cap (> 1: over), the larger of translation and rotation."""
        r = speed[0] / self.max_speed
        if self.max_angular_speed is not None:
            r = max(r, speed[1] / self.max_angular_speed)
        return r

    def apply(self, previous: np.ndarray, position: np.ndarray, velocity: np.ndarray,
              acceleration: np.ndarray) -> tuple[bool, float, float]:
        """Scale, in place, the step ``previous -> position`` of each arm whose TCP would exceed a cap.

        Args:
            previous: (14,) the last command [rad].
            position: (14,) the new command [rad]; modified in place.
            velocity: (14,) its velocity [rad/s]; scaled with the step, in place.
            acceleration: (14,) its acceleration [rad/s^2]; zeroed on a scaled arm (held at the cap).

        Returns:
            ``(scaled, requested, streamed)``: whether an arm was scaled, and the fastest TCP
            translation speed before and after [m/s].
        """
        if self._last is None:
            self.reset(previous)
        new, requested, streamed, scaled = {}, 0.0, 0.0, False
        for arm in self.arms:
            tcp = self._fk(arm, position)
            speed = self._speed(arm, tcp)
            requested = max(requested, speed[0])
            ratio = self._over(speed)
            if ratio > 1.0:
                scaled = True
                sl = self.slices[arm]
                step = position[sl] - previous[sl]
                scale = 1.0
                for _ in range(6):  # the TCP step is near-linear in a 4 ms joint step: one or two rounds
                    scale *= 0.999 / ratio
                    position[sl] = previous[sl] + scale * step
                    tcp = self._fk(arm, position)
                    speed = self._speed(arm, tcp)
                    ratio = self._over(speed)
                    if ratio <= 1.0:
                        break
                else:  # never found (cannot happen for a smooth FK): hold the arm
                    position[sl] = previous[sl]
                    tcp, speed, scale = self._last[arm], (0.0, 0.0), 0.0
                velocity[sl] *= scale
                acceleration[sl] = 0.0
            new[arm] = tcp
            streamed = max(streamed, speed[0])
        self._last = new
        return scaled, requested, streamed
