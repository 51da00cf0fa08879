"""The simulated YuMi: the :class:`~vitac.runtime.robot.Robot` interface on a sim clock.

Each of the 14 joints follows its commanded position with a first-order lag plus the
commanded velocity as feed-forward, like a position-controlled servo loop::

    dq/dt = dq_cmd + (q_cmd - q) / tau,    |dq/dt| <= velocity_limit,    lower <= q <= upper

integrated once per :meth:`SimRobot.step` (one servo period, 4 ms at 250 Hz). Commands
outside the joint limits are clipped and recorded as :class:`LimitViolation` events (the
environment turns them into a ``joint_limit`` collision, as a real controller would stop
the arm); commanded speeds above the limits are clipped and recorded too (not a collision).
Grippers (openings in [m], ``(left, right)``) follow their command with their own lag and
speed limit, and cannot close below the thickness of what they pinch
(:meth:`SimRobot.set_gripper_obstruction`). The clock is the simulation's: it advances only
in :meth:`step`, so tests and evaluations run faster than real time and deterministically.
The real ABB EGM backend implements the same interface.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from vitac.runtime.errors import InputError, describe_array
from vitac.runtime.robot import Robot, RobotState
from vitac.runtime.sim.sim_config import SimRobotConfig
from vitac.runtime.spaces import ARM_JOINT_NAMES

__all__ = ["SimRobot", "LimitViolation"]


@dataclasses.dataclass(frozen=True)
class LimitViolation:
    """A command the simulated controller had to clip.

    Attributes:
        time_s: sim time of the command [s].
        kind: ``"position"`` (a joint limit) or ``"velocity"`` (a speed limit).
        joint: joint name.
        value: commanded value [rad] or [rad/s].
        lower, upper: the limits.
    """

    time_s: float
    kind: str
    joint: str
    value: float
    lower: float
    upper: float

    def __str__(self) -> str:
        unit = "rad" if self.kind == "position" else "rad/s"
        return (f"{self.kind} command {self.value:.4f} {unit} for {self.joint} outside "
                f"[{self.lower:.4f}, {self.upper:.4f}] at t = {self.time_s:.3f} s")


class SimRobot(Robot):
    """A 14-joint dual-arm robot with tracking lag, limit enforcement and a sim clock.

    Args:
        lower, upper: (14,) joint limits [rad] (:data:`ARM_JOINT_NAMES` order).
        velocity_limit: (14,) joint speed limits [rad/s].
        q0: (14,) initial joint positions [rad] (clipped to the limits).
        gripper0: (2,) initial gripper openings [m].
        config: lag and gripper settings.
        tolerance: a command beyond a limit by more than this is a violation [rad].
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, velocity_limit: np.ndarray, q0: np.ndarray,
                 gripper0: np.ndarray | None = None, config: SimRobotConfig | None = None,
                 tolerance: float = 1e-6):
        self.config = config if config is not None else SimRobotConfig()
        self.servo_period = self.config.servo_period_s
        self.lower = self._vec("lower", lower, 14)
        self.upper = self._vec("upper", upper, 14)
        self.velocity_limit = self._vec("velocity_limit", velocity_limit, 14)
        if np.any(self.lower > self.upper) or np.any(self.velocity_limit <= 0):
            raise InputError("limits", "lower <= upper and velocity_limit > 0", "inconsistent limits")
        self.tolerance = float(tolerance)
        g0 = np.zeros(2) if gripper0 is None else self._vec("gripper0", gripper0, 2)
        self.reset(self._vec("q0", q0, 14), g0)

    @staticmethod
    def _vec(name: str, x: np.ndarray, n: int) -> np.ndarray:
        a = np.asarray(x, dtype=float)
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise InputError(name, f"finite ({n},)", describe_array(a) if a.shape != (n,) else f"values {a.tolist()}")
        return a.copy()

    def reset(self, q0: np.ndarray, gripper0: np.ndarray, time_s: float = 0.0) -> None:
        """Put the robot at rest at ``q0`` [rad] with openings ``gripper0`` [m]; clock to ``time_s``."""
        self.time_s = float(time_s)
        self._q = np.clip(self._vec("q0", q0, 14), self.lower, self.upper)
        self._dq = np.zeros(14)
        self._q_cmd = self._q.copy()
        self._dq_cmd = np.zeros(14)
        self._g = np.clip(self._vec("gripper0", gripper0, 2), 0.0, self.config.gripper_max_opening_m)
        self._g_cmd = self._g.copy()
        self._g_min = np.zeros(2)
        self.violations: list[LimitViolation] = []
        self._pending: list[LimitViolation] = []
        self.commands = 0

    # ------------------------------------------------------------------ Robot interface
    def read_state(self) -> RobotState:
        """Measured joint positions/velocities and gripper openings, stamped with the sim clock."""
        return RobotState(timestamp=self.time_s, joint_positions=self._q.copy(), joint_velocities=self._dq.copy(),
                          gripper=self._g.copy(), connected=True)

    def command_joints(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> np.ndarray:
        """Set the joint targets (14,) [rad] and feed-forward velocities (14,) [rad/s].

        Returns:
            The targets actually used, clipped to the joint limits.

        Raises:
            InputError: not a finite (14,) vector.
        """
        q = self._vec("positions", positions, 14)
        dq = np.zeros(14) if velocities is None else self._vec("velocities", velocities, 14)
        bad = np.flatnonzero((q < self.lower - self.tolerance) | (q > self.upper + self.tolerance))
        for i in bad:
            self._record(LimitViolation(self.time_s, "position", ARM_JOINT_NAMES[i], float(q[i]),
                                        float(self.lower[i]), float(self.upper[i])))
        fast = np.flatnonzero(np.abs(dq) > self.velocity_limit * (1 + 1e-9))
        for i in fast:
            self._record(LimitViolation(self.time_s, "velocity", ARM_JOINT_NAMES[i], float(dq[i]),
                                        float(-self.velocity_limit[i]), float(self.velocity_limit[i])))
        self._q_cmd = np.clip(q, self.lower, self.upper)
        self._dq_cmd = np.clip(dq, -self.velocity_limit, self.velocity_limit)
        self.commands += 1
        return self._q_cmd.copy()

    def command_grippers(self, openings: np.ndarray) -> np.ndarray:
        """Set the gripper opening targets (2,) [m]; returns them clipped to ``[0, max_opening]``."""
        g = self._vec("openings", openings, 2)
        self._g_cmd = np.clip(g, 0.0, self.config.gripper_max_opening_m)
        return self._g_cmd.copy()

    # ------------------------------------------------------------------ simulation
    def _record(self, v: LimitViolation) -> None:
        self.violations.append(v)
        self._pending.append(v)

    def take_violations(self) -> list[LimitViolation]:
        """Violations recorded since the last call (the environment reports them to the world)."""
        out, self._pending = self._pending, []
        return out

    def set_gripper_obstruction(self, min_openings: np.ndarray) -> None:
        """Fingers cannot close below ``min_openings`` (2,) [m] (the thickness they pinch; 0 = free)."""
        self._g_min = np.clip(self._vec("min_openings", min_openings, 2), 0.0, self.config.gripper_max_opening_m)

    def step(self, dt: float | None = None) -> RobotState:
        """Advance the servo loop by ``dt`` [s] (default one servo period); returns the new state."""
        dt = self.servo_period if dt is None else float(dt)
        if not dt > 0:
            raise InputError("dt", "a time step > 0 [s]", repr(dt))
        cfg = self.config
        alpha = min(1.0, dt / cfg.tracking_time_constant_s)
        v = self._dq_cmd + (self._q_cmd - self._q) * (alpha / dt)
        v = np.clip(v, -self.velocity_limit, self.velocity_limit)
        q = np.clip(self._q + v * dt, self.lower, self.upper)
        self._dq = (q - self._q) / dt
        self._q = q
        beta = min(1.0, dt / cfg.gripper_time_constant_s)
        dg = np.clip((self._g_cmd - self._g) * beta, -cfg.gripper_speed_max_m_s * dt, cfg.gripper_speed_max_m_s * dt)
        self._g = np.clip(np.maximum(self._g + dg, self._g_min), 0.0, cfg.gripper_max_opening_m)
        self.time_s += dt
        return self.read_state()
