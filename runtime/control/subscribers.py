"""What watches a tracing run: the subscriber base, the event stream and the status telemetry.

A run publishes one :class:`~vitac.runtime.control.step_record.StepRecord` per policy step
and one :class:`~vitac.runtime.control.step_record.RunEvent` per notable moment to its
subscribers, in the order given (the openpi pattern: the loop owns only the loop). The
episode recorder (:mod:`~vitac.runtime.control.episode_recorder`) and the simulator's truth
tracker (:mod:`~vitac.runtime.control.truth_tracker`) are subscribers too.

A subscriber may raise :class:`~vitac.runtime.control.states.ControllerFault` from
:meth:`RunSubscriber.on_step` (the recorder does when the disk fails): the run trips a
controlled stop. Anything else it raises is a bug and also stops the run.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any

import numpy as np

from vitac.runtime.control.events import EventBus
from vitac.runtime.control.step_record import RunEvent, StepRecord

__all__ = ["RunSubscriber", "EventStream", "RunTelemetry", "TelemetryTracker"]


class RunSubscriber:
    """Receives a run's records; override what you need (both default to nothing)."""

    def on_step(self, record: StepRecord) -> None:
        """One policy step (called on the step thread)."""

    def on_event(self, event: RunEvent) -> None:
        """One event (called on whichever thread raised it)."""


class EventStream(RunSubscriber):
    """Run events onto the controller's :class:`~vitac.runtime.control.events.EventBus` (SSE, logs).

    Args:
        bus: the fan-out.
        episode_id: stamped on every event.
    """

    def __init__(self, bus: EventBus, episode_id: str):
        self.bus, self.episode_id = bus, episode_id

    def on_event(self, event: RunEvent) -> None:
        self.bus.publish(event.kind, episode_id=self.episode_id, message=event.message, time_s=event.time_s,
                         **event.data)


@dataclasses.dataclass
class RunTelemetry:
    """The newest step figures, for the status endpoint (SI units as suffixed).

    Attributes:
        completion: the latest predicted completion ``Î_t``, None before one.
        contact: ``{present, u, v, offset_px}`` of the latest tactile frame [px].
        tcp_speed_mps: the sliding TCP's commanded speed after the clamp [m/s].
        manipulability: ``{left, right}`` Yoshikawa index (paper eq. 1), None before one.
        inference_ms: compute time of the newest inference [ms].
        policy_hz: measured policy rate over the last 30 steps [Hz].
    """

    completion: float | None = None
    contact: dict[str, Any] = dataclasses.field(
        default_factory=lambda: {"present": False, "u": None, "v": None, "offset_px": None})
    tcp_speed_mps: float = 0.0
    manipulability: dict[str, float | None] = dataclasses.field(default_factory=lambda: {"left": None, "right": None})
    inference_ms: float | None = None
    policy_hz: float | None = None


class TelemetryTracker(RunSubscriber):
    """Keeps :class:`RunTelemetry` and the latest views (top image, tactile image with the contact drawn).

    Args:
        max_tcp_speed_mps: the speed cap, so the reported speed is what was allowed [m/s].
    """

    def __init__(self, max_tcp_speed_mps: float):
        self.max_tcp_speed_mps = float(max_tcp_speed_mps)
        self.telemetry = RunTelemetry()
        self.views: dict[str, np.ndarray] = {}
        self._step_times: collections.deque[float] = collections.deque(maxlen=31)

    def on_step(self, record: StepRecord) -> None:
        from vitac.runtime.contact import draw_contact

        obs, tel = record.observation, self.telemetry
        tactile = obs.frames["tactile"].image
        contact = obs.contact
        if contact is None:
            tel.contact = {"present": False, "u": None, "v": None, "offset_px": None}
        else:
            cu, cv = (tactile.shape[1] - 1) / 2.0, (tactile.shape[0] - 1) / 2.0
            tel.contact = {"present": True, "u": float(contact.u), "v": float(contact.v),
                           "offset_px": float(math.hypot(contact.u - cu, contact.v - cv))}
        self.views = {"top": obs.frames["top"].image, "tactile": draw_contact(tactile, contact, free_end=obs.free_end)}
        if record.action is not None:
            tel.completion = record.action.completion
        if record.manipulability is not None:
            tel.manipulability = {a: float(w) for a, w in record.manipulability.w.items()}
        if record.compute_s:
            tel.inference_ms = record.compute_s[-1] * 1e3
        if record.target is not None:
            tel.tcp_speed_mps = min(record.target.tcp_speed_mps, self.max_tcp_speed_mps)
        if record.faulted or record.completion_stop:
            return
        self._step_times.append(obs.now)
        if len(self._step_times) == self._step_times.maxlen:
            span = self._step_times[-1] - self._step_times[0]
            tel.policy_hz = (len(self._step_times) - 1) / span if span > 0 else None
