"""Simulator only: follows the ground truth of a run and classifies its outcome (paper IV-D).

The outcome of a simulated trial is decided from the simulator's truth, not from what the
policy believed: the farthest arc length reached, whether the grasp still holds, where it
was lost, and a collision. :class:`SimTruthTracker` subscribes to the run's step records
and, at the end, gives the outcome fields the evaluation and the episode file store
(:func:`vitac.runtime.evaluation.outcome.classify_outcome`, the one definition sim and reports share).
"""
from __future__ import annotations

from typing import Any

from vitac.runtime.control.step_record import StepRecord
from vitac.runtime.control.subscribers import RunSubscriber
from vitac.runtime.evaluation.outcome import Outcome, classify_outcome, completion_ratio

__all__ = ["SimTruthTracker"]


class SimTruthTracker(RunSubscriber):
    """Farthest arc reached and where the grasp was lost, over a simulated run.

    Attributes:
        max_arc_m: the farthest arc length traced so far [m].
        lost_at_arc_m: the arc length at which the grasp was first seen lost [m], None while held.
    """

    def __init__(self) -> None:
        self.max_arc_m = 0.0
        self.lost_at_arc_m: float | None = None

    def on_step(self, record: StepRecord) -> None:
        if record.observation.truth is not None:
            self.track(record.observation.truth)

    def track(self, truth: Any) -> None:
        """Fold one truth sample (:class:`~vitac.runtime.sim.truth.SimTruth`) in."""
        self.max_arc_m = max(self.max_arc_m, float(truth.arc_length_m))
        if not truth.holding and self.lost_at_arc_m is None:
            self.lost_at_arc_m = float(truth.arc_length_m)

    def outcome(self, truth: Any, time_s: float) -> dict[str, Any]:
        """The outcome fields at the end of the run, given the final truth and the run time [s]."""
        self.track(truth)
        outcome = classify_outcome(max_arc_reached_m=self.max_arc_m, final_arc_m=float(truth.arc_length_m),
                                   length_m=float(truth.length_m), holding_at_end=bool(truth.holding),
                                   collision=truth.collision is not None, lost_at_arc_m=self.lost_at_arc_m)
        ratio = completion_ratio(float(truth.arc_length_m), float(truth.length_m), self.lost_at_arc_m)
        return {"outcome": outcome.value, "completion_ratio": float(ratio),
                "end_error_m": float(truth.arc_length_m) - float(truth.length_m),
                "success_time_s": time_s if outcome == Outcome.SUCCESS else None,
                "labelled": True, "source": "sim ground truth", "sim_event": truth.event}
