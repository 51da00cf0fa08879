"""The leader contract: connect, calibrate, read the leader state, send feedback, disconnect.

As LeRobot's teleoperators, but with feedback that works and no silent fallback: a leader
whose device fails raises :class:`LeaderError` naming the port and the reason; it never
substitutes a fake device.

Two kinds of leader:

- ``joint`` (a kinematic replica, GELLO-style; the paper's): :attr:`LeaderState.joints` are
  the follower's 14 joint angles [rad] the replica's pose maps to (after the per-joint
  :class:`JointCalibration`), left arm first, each arm in vitac's order (YuMi axes 1, 2, 7,
  3, 4, 5, 6; :data:`vitac.runtime.spaces.ARM_JOINT_NAMES`);
- ``twist`` (a SpaceMouse-like 6-DoF device): :attr:`LeaderState.twist` is the commanded TCP
  velocity of :attr:`LeaderState.arm` [m/s, rad/s] in the frame the device documents; the
  source integrates it into a pose target.

Grippers: :attr:`LeaderState.grippers` are follower openings (left, right) [m], mapped from
the leader's trigger joints to the gripper range.
"""
from __future__ import annotations

import abc
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from vitac.runtime.atomic_files import write_text_atomic
from vitac.runtime.errors import ControllerError, InputError, describe_array

__all__ = ["LeaderError", "LeaderState", "Feedback", "FEEDBACK_PATTERNS", "JointCalibration", "Leader"]

#: vibration patterns a haptic channel understands
FEEDBACK_PATTERNS = ("off", "steady", "pulse", "double")


class LeaderError(ControllerError):
    """A leader device could not be opened or stopped answering.

    Attributes:
        port: the device (serial port, HID path, ``sim``).
        reason: what went wrong.
    """

    def __init__(self, port: str, reason: str):
        self.port, self.reason = port, reason
        super().__init__(f"leader on {port}: {reason}")


@dataclasses.dataclass(frozen=True)
class LeaderState:
    """One reading of the leader.

    Attributes:
        timestamp: ``time.monotonic()`` of the reading (the simulator's clock in sim) [s].
        joints: (14,) follower joint angles [rad] the leader maps to (``joint`` leaders), else None.
        grippers: (2,) follower gripper openings (left, right) [m].
        deadman: the operator's enable (a pedal or button; a replica without one: True).
        raw: the device's own readings (servo angles [rad], axis values), for the episode's
            ``/action_raw/joint``.
        twist: (6,) TCP velocity ``(vx, vy, vz, wx, wy, wz)`` [m/s, rad/s] (``twist`` leaders), else None.
        arm: the arm a ``twist`` leader drives (``left``/``right``), else None.
    """

    timestamp: float
    joints: np.ndarray | None
    grippers: np.ndarray
    deadman: bool = True
    raw: np.ndarray | None = None
    twist: np.ndarray | None = None
    arm: str | None = None


@dataclasses.dataclass(frozen=True)
class Feedback:
    """Operator feedback per arm: vibration ``intensity`` in [0, 1] and ``pattern`` (one of
    :data:`FEEDBACK_PATTERNS`; ``off`` means intensity 0)."""

    intensity: dict[str, float]
    pattern: dict[str, str]

    @classmethod
    def off(cls) -> "Feedback":
        return cls({"left": 0.0, "right": 0.0}, {"left": "off", "right": "off"})

    def __post_init__(self) -> None:
        for arm in ("left", "right"):
            i, p = self.intensity.get(arm), self.pattern.get(arm)
            if i is None or not (math.isfinite(i) and 0.0 <= i <= 1.0):
                raise InputError(f"feedback.intensity.{arm}", "a value in [0, 1]", repr(i))
            if p not in FEEDBACK_PATTERNS:
                raise InputError(f"feedback.pattern.{arm}", f"one of {FEEDBACK_PATTERNS}", repr(p))


@dataclasses.dataclass(frozen=True)
class JointCalibration:
    """Leader angle -> follower angle per joint: ``q = sign * raw + offset`` [rad].

    Found by putting leader and follower in one known pose (:meth:`from_pose`). Multi-turn
    servos may report a pose ``2 pi k`` away; :meth:`rewrap` picks, per joint, the ``k`` that
    puts the mapped angle nearest a reference (the follower's measured joints at start).
    """

    sign: np.ndarray
    offset: np.ndarray

    def __post_init__(self) -> None:
        s, o = np.asarray(self.sign, float), np.asarray(self.offset, float)
        if s.shape != o.shape or s.ndim != 1 or not np.all(np.isin(s, (-1.0, 1.0))) or not np.all(np.isfinite(o)):
            raise InputError("calibration", "sign in {-1, +1} and finite offsets, both (n,)",
                             f"sign {describe_array(s)}, offset {describe_array(o)}")

    @classmethod
    def from_pose(cls, raw: np.ndarray, follower: np.ndarray, sign: np.ndarray) -> "JointCalibration":
        raw, follower, sign = (np.asarray(x, float) for x in (raw, follower, sign))
        return cls(sign, follower - sign * raw)

    def apply(self, raw: np.ndarray) -> np.ndarray:
        return self.sign * np.asarray(raw, float) + self.offset

    def rewrap(self, raw: np.ndarray, reference: np.ndarray) -> "JointCalibration":
        """The same calibration with offsets shifted by ``2 pi k`` so ``apply(raw)`` is within pi of ``reference``."""
        q = self.apply(raw)
        k = np.round((np.asarray(reference, float) - q) / (2 * np.pi))
        return JointCalibration(self.sign, self.offset + 2 * np.pi * k)

    def save(self, path: str | Path) -> None:
        """Write as JSON (atomically)."""
        write_text_atomic(path, json.dumps({"sign": self.sign.tolist(), "offset_rad": self.offset.tolist()}, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> "JointCalibration":
        from vitac.runtime.errors import ConfigError

        try:
            doc = json.loads(Path(path).read_text())
            return cls(np.asarray(doc["sign"], float), np.asarray(doc["offset_rad"], float))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError("calibration", str(path), f"a calibration JSON with 'sign' and 'offset_rad' ({exc})",
                              path) from None


class Leader(abc.ABC):
    """What the operator moves.

    Attributes:
        name: what it is (``dynamixel``, ``spacemouse``, ``sim``), recorded in the episode.
        kind: ``joint`` or ``twist`` (module docstring).
        port: the device it talks to (errors name it).
    """

    name: str = "leader"
    kind: str = "joint"
    port: str = ""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the device. Raises :class:`LeaderError` (port and reason); never falls back to a fake."""

    def calibrate(self, follower_q: np.ndarray) -> None:
        """The leader is held in the follower's pose ``follower_q`` (14,) [rad]: record the mapping.
        Leaders without joint calibration (a 6-DoF device, the simulator) do nothing."""

    @abc.abstractmethod
    def read(self) -> LeaderState:
        """The newest leader state. Raises :class:`LeaderError` when the device stops answering."""

    def send_feedback(self, feedback: Feedback) -> None:
        """Drive the operator's vibration motors (no-op for a leader without any)."""

    def align(self, follower_q: np.ndarray) -> None:
        """Before the engage check: resolve what the device cannot know by itself against the follower's
        measured joints ``follower_q`` (14,) [rad] (a replica's ``2 pi`` turns); default nothing."""

    def start_episode(self) -> None:
        """A recording run begins (the simulated operator takes the replica afresh; devices: nothing)."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Release the device (feedback off first); idempotent."""
