"""The typed records of a tracing run: one per policy step, one per event, and how the run ended.

The run (:mod:`vitac.runtime.control.tracing_run`) owns only its loop, observe -> infer ->
act. Everything that watches the loop — the episode recorder, the status telemetry, the
event stream, the simulator's truth tracker — receives these records through
:class:`~vitac.runtime.control.subscribers.RunSubscriber` and never reaches into the run.
"""
from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.camera import Frame
from vitac.runtime.contact import Contact, FreeEnd
from vitac.runtime.control.action_to_joints import JointTarget
from vitac.runtime.control.chunk_runner import StepAction
from vitac.runtime.control.safety import ManipulabilityVerdict
from vitac.runtime.control.states import ControllerState, Fault
from vitac.runtime.robot import RobotState

__all__ = ["RunPhase", "Observation", "StepRecord", "RunEvent", "RunSummary"]


class RunPhase(str, enum.Enum):
    """Where a run is: ``priming`` (first inference, arm at rest) -> ``running`` ->
    ``stopping`` (controlled deceleration) -> ``done`` (at rest, ready to finish)."""

    PRIMING = "priming"
    RUNNING = "running"
    STOPPING = "stopping"
    DONE = "done"


@dataclasses.dataclass(frozen=True)
class Observation:
    """What the run saw at one policy step.

    Attributes:
        step: policy step ``t``.
        now: plant clock at the observation [s].
        time_s: run time since the first action [s] (0 while priming).
        robot: the measured robot state.
        frames: camera name -> newest frame (``top``, ``tactile``).
        state_vector: (16,) the policy state in the source's state space, raw units.
        contact: the tactile contact, None = no contact (None also while priming: not extracted).
        truth: simulator ground truth (:class:`~vitac.runtime.sim.truth.SimTruth`), None on hardware.
        free_end: the object's free end seen in the tactile image, None = not seen (or not
            looked for: only with the tactile-end stop rule).
    """

    step: int
    now: float
    time_s: float
    robot: RobotState
    frames: dict[str, Frame | None]
    state_vector: np.ndarray
    contact: Contact | None = None
    truth: Any | None = None
    free_end: FreeEnd | None = None

    @property
    def complete(self) -> bool:
        """Both images present (a step can be recorded)."""
        return all(self.frames.get(c) is not None for c in ("top", "tactile"))


@dataclasses.dataclass(frozen=True)
class StepRecord:
    """One policy step as the loop took it.

    Attributes:
        observation: what was seen.
        action: the source's action for the step, None when it had none (starved: the arm
            was held) or the step ended before it (fault).
        target: the joint target streamed, None when nothing was streamed (starved, the
            completion stop, a fault).
        manipulability: the step's manipulability verdict, None when not evaluated.
        completion_stop: the completion rule ended the run at this step.
        faulted: the step faulted after observing; the record keeps its observation.
        max_servo_gap_s: the longest servo period of the run so far [s].
        compute_s: wall time of the inferences that finished since the last record [s].
    """

    observation: Observation
    action: StepAction | None = None
    target: JointTarget | None = None
    manipulability: ManipulabilityVerdict | None = None
    completion_stop: bool = False
    faulted: bool = False
    max_servo_gap_s: float = 0.0
    compute_s: tuple[float, ...] = ()

    @property
    def step(self) -> int:
        return self.observation.step


@dataclasses.dataclass(frozen=True)
class RunEvent:
    """A notable moment of a run (state change, fault, warning, chunk, completion).

    Attributes:
        kind: ``state``, ``fault``, ``warning``, ``chunk``, ``completion``, ``info``.
        message: one line for people.
        time_s: run time [s].
        data: JSON-friendly payload.
    """

    kind: str
    message: str
    time_s: float
    data: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class RunSummary:
    """How a run ended.

    Attributes:
        episode_id: the episode's id (file stem).
        path: the episode file, None when recording is off.
        state: COMPLETED, STOPPED or FAULT.
        stop_reason: ``completion`` (or ``tactile_end``, the stop rule's tactile end), ``stop``,
            ``max_duration`` or the fault kind.
        fault: the fault, if any.
        steps: policy steps taken.
        duration_s: from the first action to rest [s].
        outcome: outcome fields (sim: the paper's class from ground truth; hardware: None
            until labelled).
        timing: servo/inference/e2e figures of the run.
    """

    episode_id: str
    path: Path | None
    state: ControllerState
    stop_reason: str
    fault: Fault | None
    steps: int
    duration_s: float
    outcome: dict[str, Any] | None
    timing: dict[str, Any]
