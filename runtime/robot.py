"""The robot interface the tracing controller drives; the simulator and ABB EGM implement it.

Joint vectors are the 14 arm joints in :data:`vitac.runtime.spaces.ARM_JOINT_NAMES` order,
in [rad] and [rad/s]; gripper openings in [m] (``(left, right)``). Time stamps are
``time.monotonic()`` seconds (or the simulator's clock for a simulated robot).
"""
from __future__ import annotations

import abc
import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class RobotState:
    """What the robot reports at one instant.

    Attributes:
        timestamp: when it was measured [s].
        joint_positions: (14,) [rad].
        joint_velocities: (14,) [rad/s].
        gripper: (2,) openings (left, right) [m].
        connected: False when the link to the robot controller is lost.
        reason: why it is not connected ("" when it is), for the fault message.
    """

    timestamp: float
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    gripper: np.ndarray
    connected: bool = True
    reason: str = ""


class Robot(abc.ABC):
    """A dual-arm robot commanded in joint positions at its servo rate."""

    #: servo period in [s] (4 ms for ABB EGM).
    servo_period: float = 0.004

    @abc.abstractmethod
    def read_state(self) -> RobotState:
        """The latest measured state."""

    @abc.abstractmethod
    def command_joints(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> np.ndarray:
        """Send joint position targets (14,) [rad] with optional velocity feed-forward [rad/s].

        Returns:
            The positions actually sent, after the backend's own limit clipping.
        """

    @abc.abstractmethod
    def command_grippers(self, openings: np.ndarray) -> np.ndarray:
        """Command gripper openings (2,) [m]; returns what was sent after clipping."""

    def reanchor(self) -> None:
        """Start the next command from the measured state, not from the last one sent (a run begins).

        A backend that limits each command's step from the previous command must forget the
        previous run's commands here: the arm may have been moved since. No-op where nothing
        is remembered (the simulator).

        Raises:
            ControllerError: there is no fresh measurement to start from.
        """

    def connect(self) -> None:
        """Open the link to the robot (no-op where there is none)."""

    def close(self) -> None:
        """Release the link; idempotent."""
