"""Recording demonstrations by teleoperation: episodes on the operator's command, a health gate, save or discard.

Paper section IV-A: demonstrations at 30 Hz with the top and tactile images, the robot
state and the leader's kinematic state as the action. A :class:`RecordingSession` runs
episodes one after another on one :class:`~vitac.runtime.control.tracing_controller.TracingController`:

1. **reset** phase: the object is laid out again (the operator; the simulator lays out a
   fresh scene), nothing is recorded;
2. **grasp**: with ``pretrace`` the controller's pre-trace (open, move to the start posture,
   the untouched-gel tactile reference, close, confirm contact); otherwise the operator
   has grasped and the configured reference stands;
3. **record**: :meth:`RecordingSession.start_episode` starts a run whose action source is
   the leader (:class:`~vitac.runtime.teleop.leader_source.LeaderSource`): every safety
   check of autonomous tracing applies, and the daemon refuses tracing while recording and
   the reverse (one controller, one run);
4. **stop** on the operator's command (:meth:`stop_episode`); the file is checked by the
   :class:`HealthGate`; :meth:`save` labels it (``vitac label``: contact, centre weight,
   completion) and keeps it, :meth:`discard` deletes it (a re-record leaves no file).

Episodes are the project's HDF5 files with ``source: teleoperation``, the operator and the
object, the follower observations, the leader's action and joints, per-stream frame ages,
the haptic commands and manipulability.
"""
from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import ControllerError

__all__ = ["RecordingConfig", "GateResult", "HealthGate", "RecordingSession", "RecordingRefused"]


class RecordingRefused(ControllerError):
    """A recording command that does not fit the session's state (the state is named)."""


class RecordingConfig(ConfigModel):
    """What a recording session records and how it judges an episode.

    Attributes:
        object: the object's name (recorded; in the simulator the preset).
        operator: who teleoperates (recorded).
        episodes: how many episodes to keep.
        pretrace: grasp with the pre-trace before each episode (the reference frame is
            captured there); False = the operator grasps.
        max_duration_s: longest episode [s].
        min_duration_s: a shorter episode fails the gate [s].
        min_rate_fraction: achieved frame rate below this fraction of the nominal fails.
        max_gap_frames: a gap of more than this many frame periods counts as dropped frames.
        max_dropped_fraction: more dropped frames than this fraction fails.
        max_frame_age_s: a frame older than this when recorded counts as stale [s].
        min_contact_fraction: tactile contact in fewer frames than this fraction fails.
        label_on_save: compute the labels when an episode is saved.
    """

    object: str = Field("cable", min_length=1, max_length=64)
    operator: str = Field("operator", min_length=1, max_length=64)
    episodes: int = Field(25, ge=1, le=10_000)
    pretrace: bool = True
    max_duration_s: float = Field(120.0, gt=0.0, le=3600.0)
    min_duration_s: float = Field(1.0, ge=0.0)
    min_rate_fraction: float = Field(0.9, gt=0.0, le=1.0)
    max_gap_frames: float = Field(1.5, gt=1.0)
    max_dropped_fraction: float = Field(0.05, ge=0.0, le=1.0)
    max_frame_age_s: float = Field(0.2, gt=0.0)
    min_contact_fraction: float = Field(0.8, ge=0.0, le=1.0)
    label_on_save: bool = True


@dataclasses.dataclass(frozen=True)
class GateResult:
    """The health gate's verdict: ``ok``, the ``reasons`` it failed, and the ``figures`` it measured."""

    ok: bool
    reasons: tuple[str, ...]
    figures: dict[str, float]


class HealthGate:
    """Checks a recorded episode before it is kept (frame rate, dropped frames, stale streams,
    tactile contact, duration; :class:`RecordingConfig` thresholds)."""

    def __init__(self, config: RecordingConfig):
        self.config = config

    def check(self, path: str | Path) -> GateResult:
        from vitac.runtime.episode import Episode

        c = self.config
        with Episode.open(path) as ep:
            n, fps = len(ep), float(ep.meta.fps)
            ts = np.asarray(ep.timestamps, float)
            preds = ep.predictions or {}
            age = np.asarray(preds.get("frame_age_ms", np.zeros(n)), float) / 1e3
            uv = np.asarray(preds.get("contact_uv_px", np.full((n, 2), np.nan)), float)
        duration = float(ts[-1] - ts[0]) if n > 1 else 0.0
        dt = np.diff(ts) if n > 1 else np.zeros(0)
        rate = (n - 1) / duration if duration > 0 else 0.0
        dropped = int(np.sum(np.maximum(np.round(dt * fps) - 1, 0)[dt > c.max_gap_frames / fps])) if dt.size else 0
        figures = {"frames": float(n), "duration_s": duration, "rate_hz": rate,
                   "dropped_frames": float(dropped), "dropped_fraction": dropped / max(n + dropped, 1),
                   "stale_frames": float(np.sum(age > c.max_frame_age_s)),
                   "contact_fraction": float(np.mean(np.all(np.isfinite(uv), axis=-1))) if n else 0.0}
        reasons = []
        if duration < c.min_duration_s:
            reasons.append(f"too short: {duration:.2f} s (at least {c.min_duration_s:g} s)")
        if rate < c.min_rate_fraction * fps:
            reasons.append(f"frame rate {rate:.1f} Hz below {c.min_rate_fraction:.0%} of {fps:g} Hz")
        if figures["dropped_fraction"] > c.max_dropped_fraction:
            reasons.append(f"{dropped} dropped frames ({figures['dropped_fraction']:.1%}, at most "
                           f"{c.max_dropped_fraction:.0%})")
        if figures["stale_frames"]:
            reasons.append(f"{int(figures['stale_frames'])} frames older than {c.max_frame_age_s:g} s (a stale stream)")
        if figures["contact_fraction"] < c.min_contact_fraction:
            reasons.append(f"tactile contact in {figures['contact_fraction']:.0%} of the frames (at least "
                           f"{c.min_contact_fraction:.0%})")
        return GateResult(not reasons, tuple(reasons), figures)


class RecordingSession:
    """Episodes by teleoperation on one controller (module docstring).

    Args:
        controller: the tracing controller (its ``episodes_dir`` receives the files).
        source: the :class:`~vitac.runtime.teleop.leader_source.LeaderSource` (a connected leader).
        config: what to record.
        subscribers: further watchers of every recorded run (the daemon's view stamps).

    Attributes:
        state: ``idle`` (between episodes), ``recording``, ``review`` (stopped, not yet saved or
            discarded), ``done`` (``episodes`` saved).
        saved: the kept episode files.
        last_gate: the health gate's verdict on the episode under review.
    """

    def __init__(self, controller, source, config: RecordingConfig, subscribers=()):
        self.controller, self.source, self.config = controller, source, config
        self.subscribers = tuple(subscribers)
        self.gate = HealthGate(config)
        self.state = "idle"
        self.saved: list[Path] = []
        self.discarded = 0
        self.pending: Path | None = None
        self.last_gate: GateResult | None = None
        self.last_prepare = None
        self._lock = threading.Lock()

    def _expect(self, *states: str) -> None:
        if self.state not in states:
            raise RecordingRefused(f"recording is {self.state}; this needs {' or '.join(states)}")

    def start_episode(self) -> str:
        """Reset and grasp (``pretrace``), then record; returns the episode id.

        Raises:
            RecordingRefused: not idle, or the grasp failed (the pre-trace's step says why).
            StartRefused: the controller refused (a trace running, a fault latched).
        """
        from vitac.runtime.control import TraceParams

        with self._lock:
            self._expect("idle")
            params = TraceParams(object_label=self.config.object, max_duration_s=self.config.max_duration_s,
                                 operator=self.config.operator)
            if self.config.pretrace:
                report = self.controller.prepare(params)
                self.last_prepare = report
                if not report.ok:
                    bad = report.steps[-1]
                    raise RecordingRefused(f"the grasp failed at {bad.name}: {bad.detail}")
            episode_id = self.controller.start(params, source=self.source, subscribers=self.subscribers)
            self.state = "recording"
            return episode_id

    def stop_episode(self, timeout_s: float = 30.0) -> GateResult:
        """End the episode (a controlled stop) and check it; the file waits for save or discard."""
        with self._lock:
            self._expect("recording")
            self.controller.stop()
            summary = self.controller.wait(timeout_s)
            if summary is None or summary.path is None:
                self.state = "idle"
                raise RecordingRefused("the episode did not end with a file (see the controller's events)")
            self.pending = Path(summary.path)
            self.last_gate = self.gate.check(self.pending)
            if summary.fault is not None:
                self.last_gate = GateResult(False, (f"the run faulted: {summary.fault.message}",) +
                                            self.last_gate.reasons, self.last_gate.figures)
            self.state = "review"
            return self.last_gate

    def save(self, force: bool = False) -> Path:
        """Keep the episode under review (labelled when configured); refused when the gate failed unless ``force``."""
        with self._lock:
            self._expect("review")
            if not self.last_gate.ok and not force:
                raise RecordingRefused("the health gate failed: " + "; ".join(self.last_gate.reasons) +
                                       " (discard and re-record, or save with force)")
            path = self.pending
            if self.config.label_on_save:
                from vitac.runtime.cli.label import label_file

                status, entry = label_file(path)
                if status == "failed":
                    raise RecordingRefused(f"labelling {path.name} failed: {entry['error']}")
            self.saved.append(path)
            self.pending = None
            self.state = "done" if len(self.saved) >= self.config.episodes else "idle"
            return path

    def discard(self) -> None:
        """Delete the episode under review (nothing is left behind)."""
        with self._lock:
            self._expect("review")
            for p in (self.pending, self.pending.with_name(self.pending.name + ".partial")):
                p.unlink(missing_ok=True)
            self.pending = None
            self.discarded += 1
            self.state = "idle"

    def status(self) -> dict[str, Any]:
        gate = self.last_gate
        return {"state": self.state, "object": self.config.object, "operator": self.config.operator,
                "saved": len(self.saved), "target": self.config.episodes, "discarded": self.discarded,
                "pending": None if self.pending is None else self.pending.name,
                "gate": None if gate is None else {"ok": gate.ok, "reasons": list(gate.reasons),
                                                   "figures": gate.figures}}
