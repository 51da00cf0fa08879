"""CommandLog: a robot wrapper that keeps every joint command sent, for checks on what left for the robot.

House rule: "what is sent to the robot is what is checked". Tests and benches wrap the
simulated (or a fake) robot in a :class:`CommandLog` and compute their figures — streamed TCP
speed, joint range, the first command of a run — from :attr:`CommandLog.sent`, not from the plan.
"""
from __future__ import annotations

import numpy as np

from vitac.runtime.robot import Robot, RobotState

__all__ = ["CommandLog"]


class CommandLog(Robot):
    """Delegates to ``inner`` and appends a copy of every joint command to :attr:`sent` ((14,) [rad])."""

    def __init__(self, inner: Robot):
        self.inner = inner
        self.sent: list[np.ndarray] = []
        self.servo_period = inner.servo_period

    def read_state(self) -> RobotState:
        return self.inner.read_state()

    def command_joints(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> np.ndarray:
        self.sent.append(np.array(positions, float))
        return self.inner.command_joints(positions, velocities)

    def command_grippers(self, openings: np.ndarray) -> np.ndarray:
        return self.inner.command_grippers(openings)
