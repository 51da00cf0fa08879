"""The controller's state machine, faults, events and status snapshot (the server's contract).

States::

    IDLE --start--> RUNNING --completion--> STOPPING --at rest--> COMPLETED
                       |    --stop()/max duration--> STOPPING --> STOPPED
                       |    --fault--> STOPPING --> FAULT (latched until reset_fault())
    COMPLETED / STOPPED --start--> RUNNING;  FAULT --reset_fault()--> IDLE

Every stop is controlled: Ruckig decelerates the arms to rest and the grasp is held.
"""
from __future__ import annotations

import dataclasses
import enum
from typing import Any

from vitac.runtime.errors import ControllerError

__all__ = ["ControllerState", "FaultKind", "Fault", "ControllerEvent", "ControllerStatus", "StartRefused",
           "ControllerFault"]


class ControllerState(str, enum.Enum):
    """Where the controller is."""

    IDLE = "idle"
    MOVING = "moving"  # a bring-up motion (pre-trace, home, park)
    RUNNING = "running"
    STOPPING = "stopping"
    COMPLETED = "completed"
    STOPPED = "stopped"
    FAULT = "fault"


class FaultKind(str, enum.Enum):
    """Why a run faulted (DESIGN.md "Runtime loop", issue 6 "Safety")."""

    NON_FINITE_OUTPUT = "non_finite_output"
    IK_FAILURE = "ik_failure"
    JOINT_LIMIT = "joint_limit"
    WORKSPACE_LIMIT = "workspace_limit"
    COLLISION = "collision"
    CONTACT_LOST = "contact_lost"
    STALE_SENSOR = "stale_sensor"
    FROZEN_SENSOR = "frozen_sensor"
    MISSED_DEADLINE = "missed_deadline"
    LINK_LOST = "link_lost"
    LOW_MANIPULABILITY = "low_manipulability"
    POLICY_ERROR = "policy_error"
    LEADER = "leader"  # the teleoperation leader failed, or never agreed with the follower
    INTERNAL = "internal"


@dataclasses.dataclass(frozen=True)
class Fault:
    """A latched fault.

    Attributes:
        kind: the category.
        message: what happened, in words (values and limits included).
        time_s: run time at which it was detected [s].
        data: JSON-friendly details (joint name, value, limit...).
    """

    kind: FaultKind
    message: str
    time_s: float = 0.0
    data: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind.value, "message": self.message, "time_s": self.time_s, "data": self.data}


class ControllerFault(ControllerError):
    """Raised inside the loop when a safety check trips; carries the :class:`Fault`."""

    def __init__(self, fault: Fault):
        self.fault = fault
        super().__init__(f"{fault.kind.value}: {fault.message}")


class StartRefused(ControllerError):
    """``start()`` was refused.

    Attributes:
        reason: why, in words (no tactile contact, no model, fault latched, already running).
        state: the controller state when it was refused.
    """

    def __init__(self, reason: str, state: ControllerState):
        self.reason, self.state = reason, state
        super().__init__(f"start refused ({state.value}): {reason}")


@dataclasses.dataclass(frozen=True)
class ControllerEvent:
    """One entry of the event stream.

    Attributes:
        time: ``time.time()`` wall clock of the event [s] (for humans and logs).
        kind: ``state``, ``fault``, ``warning``, ``chunk``, ``completion``, ``episode``, ``info``.
        data: JSON-friendly payload.
    """

    time: float
    kind: str
    data: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"time": self.time, "kind": self.kind, "data": self.data}


@dataclasses.dataclass(frozen=True)
class ControllerStatus:
    """A snapshot of the controller for the status endpoint (all floats SI unless suffixed).

    Attributes:
        state: the state machine's state.
        episode_id: the current or last episode, None before the first run.
        step: policy steps taken in this run.
        time_s: run time [s].
        completion: the latest predicted completion for the current step, None before one.
        contact: ``{present, u, v, offset_px}`` of the latest tactile frame.
        tcp_speed_mps: sliding-arm TCP speed [m/s].
        manipulability: ``{left, right}`` Yoshikawa index (paper eq. 1).
        rates: ``{policy_hz, servo_hz}`` measured.
        latencies: ``{inference_ms, e2e_ms}`` measured.
        fault: the latched fault or None.
        stop_reason: why the last run ended (``completion``, ``tactile_end``, ``stop``, ``max_duration``, fault kind).
    """

    state: ControllerState
    episode_id: str | None = None
    step: int = 0
    time_s: float = 0.0
    completion: float | None = None
    contact: dict[str, Any] = dataclasses.field(
        default_factory=lambda: {"present": False, "u": None, "v": None, "offset_px": None})
    tcp_speed_mps: float = 0.0
    manipulability: dict[str, float | None] = dataclasses.field(
        default_factory=lambda: {"left": None, "right": None})
    rates: dict[str, float | None] = dataclasses.field(default_factory=lambda: {"policy_hz": None, "servo_hz": None})
    latencies: dict[str, float | None] = dataclasses.field(
        default_factory=lambda: {"inference_ms": None, "e2e_ms": None})
    fault: Fault | None = None
    stop_reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (the REST status body)."""
        return {"state": self.state.value, "episode_id": self.episode_id, "step": self.step,
                "time_s": self.time_s, "completion": self.completion, "contact": dict(self.contact),
                "tcp_speed_mps": self.tcp_speed_mps, "manipulability": dict(self.manipulability),
                "rates": dict(self.rates), "latencies": dict(self.latencies),
                "fault": None if self.fault is None else {"kind": self.fault.kind.value,
                                                           "message": self.fault.message},
                "stop_reason": self.stop_reason}
