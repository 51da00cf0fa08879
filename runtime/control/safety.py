"""The run-time safety checks of the tracing loop; each trip is a :class:`ControllerFault`.

Checked every policy step: robot link, measured joints inside the limits, every camera
fresh and not frozen (:class:`~vitac.runtime.capture.StreamMonitor`), tactile contact
present (lost for ``contact_lost_frames`` consecutive frames = the object dropped), and
manipulability (paper eq. 1): below ``lambda_w * w_max`` a warning (the paper's
teleoperator alert, section IV-B), below ``manipulability_floor_ratio * w_max`` a fault.
Checked every servo tick by :class:`DeadlineMonitor`: the period between two commands.
The IK, non-finite and workspace checks live with the mapping
(:mod:`vitac.runtime.control.action_to_joints`).
"""
from __future__ import annotations

import collections
import dataclasses

import numpy as np

from vitac.runtime.camera import Frame
from vitac.runtime.capture import StreamMonitor
from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.control.states import ControllerFault, Fault, FaultKind
from vitac.runtime.robot import RobotState
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS

__all__ = ["SafetyMonitor", "ManipulabilityVerdict", "DeadlineMonitor"]


@dataclasses.dataclass(frozen=True)
class ManipulabilityVerdict:
    """Manipulability of both arms at one step.

    Attributes:
        w: arm -> Yoshikawa index (paper eq. 1).
        ratio: arm -> ``w / w_max``.
        warning: arms below ``lambda_w * w_max`` now.
        new_warning: arms that crossed below it at this step (edge, for the event stream).
        fault: the ``low_manipulability`` fault when an arm is below the floor, else None
            (the caller publishes the warnings first, then raises it).
    """

    w: dict[str, float]
    ratio: dict[str, float]
    warning: tuple[str, ...]
    new_warning: tuple[str, ...]
    fault: Fault | None = None


class SafetyMonitor:
    """Policy-rate checks for one run.

    Args:
        config: thresholds.
        lower: (14,) joint lower limits [rad].
        upper: (14,) joint upper limits [rad].
        manipulability: a :class:`~vitac.runtime.kinematics.manipulability.ManipulabilityMonitor`, or None.
        cameras: the stream names to watch.
        joint_limit_tolerance: measured joints may exceed a limit by this much [rad].
    """

    def __init__(self, config: ControllerConfig, lower: np.ndarray, upper: np.ndarray, manipulability=None,
                 cameras: tuple[str, ...] = ("top", "tactile"), joint_limit_tolerance: float = 0.01):
        self.config, self.manipulability = config, manipulability
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.tol = float(joint_limit_tolerance)
        self.streams = {c: StreamMonitor(c, config.stale_timeout_s, config.frozen_frames) for c in cameras}
        self.reset()

    def reset(self) -> None:
        self.contact_missing = 0
        self._warned: set[str] = set()
        for m in self.streams.values():
            m.reset()

    def check_robot(self, state: RobotState, time_s: float) -> None:
        """Link up and measured joints inside the limits."""
        if not state.connected:
            raise ControllerFault(Fault(FaultKind.LINK_LOST, "the robot link is down (no feedback, motors off or "
                                        "robot program stopped)", time_s))
        q = np.asarray(state.joint_positions, float)
        bad = np.flatnonzero((q < self.lower - self.tol) | (q > self.upper + self.tol) | ~np.isfinite(q))
        if bad.size:
            i = int(bad[0])
            raise ControllerFault(Fault(
                FaultKind.JOINT_LIMIT, f"joint {ARM_JOINT_NAMES[i]} at {q[i]:.4f} rad is outside its limits "
                f"[{self.lower[i]:.4f}, {self.upper[i]:.4f}] rad", time_s,
                {"joint": ARM_JOINT_NAMES[i], "value": float(q[i]),
                 "limits": [float(self.lower[i]), float(self.upper[i])]}))

    def check_frames(self, frames: dict[str, Frame | None], now: float, time_s: float) -> None:
        """Every watched camera fresh and not frozen."""
        for name, mon in self.streams.items():
            problem = mon.check(frames.get(name), now)
            if problem is not None:
                kind = FaultKind.STALE_SENSOR if problem.kind == "stale" else FaultKind.FROZEN_SENSOR
                raise ControllerFault(Fault(kind, problem.message, time_s,
                                            {"camera": name, "age_s": problem.age_s,
                                             "identical_frames": problem.identical_frames}))

    def check_contact(self, present: bool, time_s: float) -> None:
        """Count consecutive frames without tactile contact; fault at ``contact_lost_frames``."""
        self.contact_missing = 0 if present else self.contact_missing + 1
        if self.contact_missing >= self.config.contact_lost_frames:
            raise ControllerFault(Fault(FaultKind.CONTACT_LOST,
                                        f"no tactile contact for {self.contact_missing} consecutive frames "
                                        f"(limit {self.config.contact_lost_frames}): the object was dropped",
                                        time_s, {"frames": self.contact_missing}))

    def check_manipulability(self, q: np.ndarray, time_s: float) -> ManipulabilityVerdict | None:
        """Warning below ``lambda_w * w_max``, fault below the floor (paper eq. 1); never raises."""
        if self.manipulability is None:
            return None
        reading = self.manipulability.update(np.asarray(q, float))
        lam, floor = self.config.manipulability_lambda_w, self.config.manipulability_floor_ratio
        warning = tuple(a for a in ARMS if reading.ratio[a] < lam)
        new = tuple(a for a in warning if a not in self._warned)
        self._warned = set(warning)
        low = [a for a in ARMS if reading.ratio[a] < floor]
        fault = None
        if low:
            a = low[0]
            fault = Fault(FaultKind.LOW_MANIPULABILITY, f"{a} arm manipulability {reading.w[a]:.3g} is "
                          f"{reading.ratio[a]:.3f} of w_max {reading.w_max[a]:.3g}, below the floor {floor}", time_s,
                          {"arm": a, "w": reading.w[a], "ratio": reading.ratio[a]})
        return ManipulabilityVerdict(dict(reading.w), dict(reading.ratio), warning, new, fault)


class DeadlineMonitor:
    """Servo-period bookkeeping: misses over ``deadline_factor`` periods and the largest gap.

    Args:
        period: nominal servo period [s].
        config: ``deadline_factor``, ``max_missed_deadlines`` (per second), ``max_servo_gap_s``,
            ``deadline_fault``.
        keep: how many periods to keep for statistics (the bench reads them).
    """

    def __init__(self, period: float, config: ControllerConfig, keep: int = 200_000):
        self.period, self.config = float(period), config
        self.periods: collections.deque[float] = collections.deque(maxlen=keep)
        self.reset()

    def reset(self) -> None:
        self._last: float | None = None
        self._misses: collections.deque[float] = collections.deque()
        self.missed = 0
        self.max_gap = 0.0
        self.periods.clear()

    def tick(self, now: float, time_s: float, armed: bool = True) -> float:
        """Record a command sent at clock ``now`` [s]; returns the period since the last one [s].

        Raises:
            ControllerFault: ``missed_deadline`` when armed and faults are on and either one gap
                exceeds ``max_servo_gap_s`` or more than ``max_missed_deadlines`` misses fall in
                the last second.
        """
        if self._last is None:
            self._last = now
            return 0.0
        gap = now - self._last
        self._last = now
        self.periods.append(gap)
        self.max_gap = max(self.max_gap, gap)
        if gap > self.config.deadline_factor * self.period:
            self.missed += 1
            self._misses.append(now)
        while self._misses and self._misses[0] < now - 1.0:
            self._misses.popleft()
        if armed and self.config.deadline_fault:
            if gap > self.config.max_servo_gap_s:
                raise ControllerFault(Fault(FaultKind.MISSED_DEADLINE,
                                            f"servo gap of {gap * 1e3:.1f} ms (limit {self.config.max_servo_gap_s * 1e3:.0f} ms)",
                                            time_s, {"gap_s": gap}))
            if len(self._misses) > self.config.max_missed_deadlines:
                raise ControllerFault(Fault(FaultKind.MISSED_DEADLINE,
                                            f"{len(self._misses)} servo periods over "
                                            f"{self.config.deadline_factor:g}x {self.period * 1e3:.0f} ms in the last second "
                                            f"(limit {self.config.max_missed_deadlines})", time_s,
                                            {"misses": len(self._misses)}))
        return gap
