"""Where a run's actions come from: one interface for the policy, the scripted expert and a human leader.

DESIGN.md "Runtime loop": the ONNX policy, a remote policy server, the scripted expert and
a human on a teleoperation leader are all *action sources* feeding the same clamp -> IK ->
collision check -> Ruckig -> robot path under the same safety checks. The loop
(:class:`~vitac.runtime.control.tracing_run.TracingRun`) only ever calls the three methods
below; a new source (the teleoperation leader of paper section IV-A) needs no change to it.

A source answers per policy step with a :class:`SourceStep`: the action for that step (or
None: nothing yet, the loop holds the arm), how long it blocked the loop with the arm held
(a synchronous inference), and the events worth publishing. A source raises
:class:`~vitac.runtime.control.states.ControllerFault` for what must stop the run (a policy
error, non-finite output, inference slower than the chunk horizon).
"""
from __future__ import annotations

import abc
import dataclasses
from typing import Any

from vitac.runtime.control.chunk_runner import StepAction
from vitac.runtime.control.step_record import Observation, RunEvent

__all__ = ["ActionSource", "SourceStep"]


@dataclasses.dataclass(frozen=True)
class SourceStep:
    """A source's answer at one policy step.

    Attributes:
        action: the action for the observation's step (raw units, the source's state space),
            None when the source has none (starved: the loop holds the arm).
        blocked_s: the source ran inline and the loop waited for it with the arm held, for
            this long [s] (a synchronous inference: measured, or the modelled latency on the
            simulated clock); None = it did not block.
        compute_s: wall time of the inferences that finished at this step [s] (telemetry).
        events: what to publish (chunk hand-overs, warnings).
        ready: (:meth:`ActionSource.prime` only) the source can act: the run clock starts.
    """

    action: StepAction | None = None
    blocked_s: float | None = None
    compute_s: tuple[float, ...] = ()
    events: tuple[RunEvent, ...] = ()
    ready: bool = False


class ActionSource(abc.ABC):
    """The loop's view of whatever produces actions.

    Attributes:
        name: what the source is (recorded in the episode: ``policy``, ``expert``, ``leader``...).
        state_space: ``cartesian`` (two TCP poses + grippers, the paper's choice) or
            ``joint`` (14 joints + grippers): the space of the actions and of the state
            vector the loop builds for the source.
        fps: the rate the source's actions are meant for [Hz].
        chunk_size: actions per chunk (1 for a source without chunks).
        episode_source: the episode's ``source`` (``deployment``; a leader: ``teleoperation``).
        stop_rule: the stop-rule settings the source's model carries
            (:class:`~vitac.runtime.model_metadata.StopRule`, None: none).
    """

    name: str = "source"
    episode_source: str = "deployment"
    state_space: str
    fps: float
    chunk_size: int = 1
    stop_rule: Any = None

    @abc.abstractmethod
    def begin(self) -> None:
        """A run starts (arm at rest at its measured state): forget everything of the last one."""

    @abc.abstractmethod
    def prime(self, observation: Observation) -> SourceStep:
        """Called each loop iteration while the run is priming, arm at rest, until the answer
        is ``ready``: the run clock then starts, and the first :meth:`act` is step 0."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> SourceStep:
        """The action for ``observation.step`` (called once per policy step while running)."""

    def timing(self) -> dict[str, Any]:
        """Figures for the episode's ``timing`` (latencies, starved steps); {} if none."""
        return {}
