"""The tracing controller: one object the CLI and the daemon drive (docs/contracts.md "Controller").

:class:`TracingController` owns the plant (robot + cameras), the policy and the state
machine (:mod:`vitac.runtime.control.states`); each :meth:`~TracingController.start` runs
one :class:`~vitac.runtime.control.tracing_run.TracingRun` to a controlled stop and records it
as an episode file in :attr:`~TracingController.episodes_dir`.

Clock modes (the thread schedules are :mod:`vitac.runtime.control.schedules`):

- **simulated clock** (``realtime=False``, simulator only): one thread steps the loop as
  fast as it can; inference latency is modelled (``sim_inference_latency_s``, or the
  measured wall time of each call). Deterministic for a seed and a modelled latency; used
  by tests, ``vitac trace`` and evaluation.
- **real time** (``realtime=True``): a servo thread (or, with ``servo_process``, a child
  process) streams Ruckig samples at the servo rate, a step thread runs the policy steps,
  inference runs on its own thread (:class:`ThreadedExecutor`); ``inference_mode="sync"``
  runs everything in one paced thread (the synchronous comparison).

Each run's actions come from a :class:`~vitac.runtime.control.policy_source.PolicySource`
(the loaded policy behind the action-source interface); its steps are recorded by an
:class:`~vitac.runtime.control.episode_recorder.EpisodeRecorder` and published on the
event bus.

``start`` refuses (:class:`StartRefused`, with ``.reason`` and ``.state``) while a run is
active, while a fault is latched, without a model, and without tactile contact.
"""
from __future__ import annotations

import datetime as _dt
import logging
import re
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.contact.extractor import ReferenceMissing
from vitac.runtime.control.action_source import ActionSource
from vitac.runtime.control.completion_stop import stop_rule_for_run
from vitac.runtime.control.config import ControllerConfig, TraceParams
from vitac.runtime.control.controller_motions import BringUpMotions
from vitac.runtime.control.episode_recorder import EpisodeRecorder
from vitac.runtime.control.events import EventBus, EventSubscription
from vitac.runtime.control.inference import LockstepExecutor, ThreadedExecutor
from vitac.runtime.control.plant import Plant
from vitac.runtime.control.policy_source import PolicySource
from vitac.runtime.control.schedules import RunSchedule
from vitac.runtime.control.states import ControllerState, ControllerStatus, Fault, StartRefused
from vitac.runtime.control.step_record import RunPhase, RunSummary
from vitac.runtime.control.subscribers import EventStream, RunSubscriber
from vitac.runtime.control.tracing_run import TracingRun
from vitac.runtime.episode.files import check_episodes_dir
from vitac.runtime.errors import ConfigError, ControllerError
from vitac.runtime.policy_base import Policy

__all__ = ["TracingController"]

log = logging.getLogger(__name__)

def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-.")[:40] or "run"


class TracingController(BringUpMotions):
    """Start/stop tracing runs on one plant with one policy.

    Args:
        plant: robot, cameras and clock (:class:`~vitac.runtime.control.plant.SimPlant` or
            :class:`~vitac.runtime.control.plant.HardwarePlant`).
        policy: the policy (None = no model loaded: ``start`` refuses).
        kinematics: the :class:`~vitac.runtime.kinematics.YumiKinematics` of the robot.
        config: controller settings.
        episodes_dir: where each run's episode file goes (created).
        realtime: wall-clock threads (True) or the simulated clock (False, sim only).
        seed: seed of the first simulated scene (each start uses the next one).
        extractor: contact extractor for the contact check (None = the default one).
        manipulability: a ManipulabilityMonitor (None = built from the kinematics).
        servo: a started :class:`~vitac.runtime.control.servo_process.ServoProcess` to stream
            from (one that owns the robot link, built with the plant's
            :class:`~vitac.runtime.control.servo_process.ServoRobot`); None = the controller
            starts one itself when ``servo_process`` is set.
    """

    def __init__(self, plant: Plant, policy: Policy | None, kinematics, config: ControllerConfig | None = None,
                 episodes_dir: str | Path = "episodes", realtime: bool = True, seed: int = 0,
                 extractor=None, manipulability=None, servo=None):
        self.config = config if config is not None else ControllerConfig()
        if not realtime and not plant.sim:
            raise ConfigError("realtime", realtime, "the simulated clock needs the simulator plant")
        self.plant, self.policy, self.kin = plant, policy, kinematics
        self.realtime = bool(realtime)
        self.episodes_dir = Path(episodes_dir)
        check_episodes_dir(self.episodes_dir)  # created; a file in the way is a ConfigError naming it
        self.seed = int(seed)
        self._runs_started = 0
        if extractor is None:
            from vitac.runtime.contact import ContactExtractor

            extractor = ContactExtractor()
        self.extractor = extractor
        self._set_reference()
        if manipulability is None:
            manipulability = kinematics.manipulability_monitor()
        self.manipulability = manipulability
        self.bus = EventBus()
        self._lock = threading.RLock()
        self._state = ControllerState.IDLE
        self._fault: Fault | None = None
        self._run: TracingRun | None = None
        self._schedule: RunSchedule | None = None
        self._done = threading.Event()
        self._done.set()
        self.last_summary: RunSummary | None = None
        #: watchers of every run (a live viewer), before the per-start ``subscribers``
        self.subscribers: list[RunSubscriber] = []
        self._executor = None
        self._servo = servo
        if servo is not None and not (realtime and self.config.servo_process and self.config.inference_mode == "async"):
            raise ConfigError("controller.servo_process", self.config.servo_process,
                              "true with inference_mode 'async' in real time when a servo process is given")
        if servo is not None and servo.owns_robot and self.config.gripper_mode != "hold":
            raise ConfigError("controller.gripper_mode", self.config.gripper_mode,
                              "'hold' when the servo process owns the robot link (no RWS calls in the servo loop)")
        self._closed = False
        self._scene_prepared = False
        self._move_abort = False
        self._collision = None
        self.last_bringup = None

    # ------------------------------------------------------------------ helpers
    def _set_reference(self) -> None:
        ref = self.plant.tactile_reference()
        if ref is not None and hasattr(self.extractor, "set_reference"):
            self.extractor.set_reference(ref)

    def _policy_rate_hz(self, source_fps: float) -> float:
        """The run's policy rate: the config's, else the source's [Hz]."""
        return float(self.config.policy_rate_hz or source_fps)

    def _preprocessing(self) -> dict:
        return dict(getattr(self.policy, "preprocessing", None) or {})

    def _executor_for_run(self):
        if self.config.inference_mode == "sync":
            return None
        if not self.realtime:
            return LockstepExecutor(self.policy, self.config.sim_inference_latency_s)
        if self._executor is None or getattr(self._executor, "policy", None) is not self.policy:
            if self._executor is not None:
                self._executor.close()
            self._executor = ThreadedExecutor(self.policy, clock=self.plant.now, cpus=self.config.inference_cpus)
        return self._executor

    @property
    def uses_servo_process(self) -> bool:
        """Whether runs stream from the servo process (real time, async, ``servo_process``)."""
        return self.realtime and self.config.inference_mode == "async" and self.config.servo_process

    def _servo_for_run(self):
        """The servo process, started on the first run and kept for the next ones (None if unused)."""
        if not self.uses_servo_process:
            return None
        if self._servo is not None and self._servo.owns_robot:
            if not self._servo.alive:
                raise StartRefused("the servo process that owned the robot link has died; restart the daemon",
                                   self._state)
            return self._servo
        if self._servo is None or not self._servo.alive:
            from vitac.runtime.control.servo_process import ServoProcess
            from vitac.runtime.control.streaming import streamer_limits

            self._servo = ServoProcess(**streamer_limits(self.kin, self.config), cpus=self.config.servo_cpus,
                                       priority=self.config.servo_priority)
            if self.config.servo_priority and not self._servo.info.get("sched_fifo"):
                log.warning("servo process runs at normal priority: SCHED_FIFO %d refused (grant CAP_SYS_NICE)",
                            self.config.servo_priority)
        return self._servo

    def _episode_id(self, label: str) -> str:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S")
        base = f"{stamp}-{_slug(label)}-{self._runs_started:04d}"
        eid, n = base, 1
        while (self.episodes_dir / f"{eid}.hdf5").exists() or (self.episodes_dir / f"{eid}.hdf5.partial").exists():
            eid, n = f"{base}-{n}", n + 1
        return eid

    def _set_state(self, state: ControllerState, **data: Any) -> None:
        with self._lock:
            self._state = state
        self.bus.publish("state", state=state.value, **data)

    # ------------------------------------------------------------------ API
    def start(self, params: TraceParams | None = None, source: ActionSource | None = None,
              subscribers: Sequence[RunSubscriber] = ()) -> str:
        """Start one trace; returns the episode id.

        Args:
            params: per-trace overrides.
            source: where this run's actions come from; None = the loaded policy
                (:class:`~vitac.runtime.control.policy_source.PolicySource`). Any other
                source (a teleoperation leader, a scripted one) runs through the same
                clamp -> IK -> Ruckig -> robot path under the same safety checks.
            subscribers: further watchers of this run's step records and events (after the
                event stream, the recorder, the telemetry, the truth tracker and
                :attr:`subscribers`, the watchers of every run).

        Raises:
            StartRefused: already running or stopping, a fault latched, no model, or no
                tactile contact (``.reason`` says which).
        """
        params = params if params is not None else TraceParams()
        with self._lock:
            if self._closed:
                raise StartRefused("the controller is closed", self._state)
            if self._state in (ControllerState.RUNNING, ControllerState.STOPPING):
                raise StartRefused("a trace is already running", self._state)
            if self._state == ControllerState.MOVING:
                raise StartRefused("a bring-up motion is running", self._state)
            if self._state == ControllerState.FAULT:
                f = self._fault
                raise StartRefused(f"a fault is latched ({f.kind.value}: {f.message}); call reset_fault() first",
                                   self._state)
            if source is None and self.policy is None:
                raise StartRefused("no model loaded", self._state)
        if params.pretrace:
            report = self.prepare(params)
            if not report.ok:
                bad = report.steps[-1]
                raise StartRefused(f"pre-trace failed at {bad.name}: {bad.detail}", self._state)
        with self._lock:
            if self._state in (ControllerState.RUNNING, ControllerState.STOPPING, ControllerState.MOVING):
                raise StartRefused(f"the controller is {self._state.value}", self._state)
            seed = self.seed + self._runs_started
            keep, self._scene_prepared = self._scene_prepared, False
            try:
                if keep:  # the pre-trace just grasped in this scene
                    self.plant.begin(seed, params.object_label, keep_scene=True)
                else:  # hardware: re-anchors at the measured state
                    self.plant.begin(seed, params.object_label)
            except StartRefused:
                raise
            except ControllerError as exc:  # no fresh measurement: nothing may move
                raise StartRefused(f"cannot start from the measured robot state: {exc}", self._state) from None
            self._set_reference()
            frames = self.plant.read_frames()
            tactile = frames.get("tactile")
            if tactile is None:
                raise StartRefused("no tactile image (is the tactile camera running?)", self._state)
            try:
                found = self.extractor.extract(tactile.image)
            except ReferenceMissing as exc:
                raise StartRefused(f"no tactile reference: {exc}", self._state) from None
            if found is None:
                raise StartRefused("no tactile contact: the sliding gripper does not feel the object", self._state)
            label = params.object_label or self.plant.object_name
            servo = self._servo_for_run()  # before the episode file: a refusal leaves nothing behind
            self._runs_started += 1
            episode_id = self._episode_id(label)
            executor = None
            if source is None:
                executor = self._executor_for_run()
                source = PolicySource(self.policy, self.config, self._policy_rate_hz(self.policy.fps), executor,
                                      self._preprocessing())
            writer = self._writer(episode_id, label, params, seed, source) if self.config.record else None
            recorder = (None if writer is None
                        else EpisodeRecorder(writer, self.kin, source.state_space, episode_id))
            run = TracingRun(episode_id=episode_id, plant=self.plant, source=source, kinematics=self.kin,
                             config=self.config, params=params, extractor=self.extractor,
                             manipulability=self.manipulability, events=EventStream(self.bus, episode_id),
                             recorder=recorder, lockstep=not self.realtime, servo=servo,
                             subscribers=(*self.subscribers, *subscribers))
            self._run = run
            self._done.clear()
            self._state = ControllerState.RUNNING
            self._schedule = RunSchedule(run, self.config, self.realtime,
                                         executor if isinstance(executor, ThreadedExecutor) else None, self._finish)
            self._schedule.start()
        return episode_id

    def _writer(self, episode_id: str, label: str, params: TraceParams, seed: int, source: ActionSource):
        from vitac.runtime.episode import EpisodeMeta, EpisodeWriter

        extra: dict[str, Any] = {"controller": self.config.model_dump(mode="json"),
                                 "params": params.model_dump(mode="json"), "episode_id": episode_id,
                                 "source": getattr(source, "episode_source", "deployment"),
                                 "action_source": source.name}
        if params.operator:
            extra["operator"] = params.operator
        values, origin = stop_rule_for_run(self.config, getattr(source, "stop_rule", None), params.completion_threshold)
        extra["stop_rule"] = {"values": values, "origin": origin}
        meta_model = self.model_metadata()
        if meta_model is not None and isinstance(source, PolicySource):
            extra["model"] = {k: meta_model.get(k) for k in ("schema", "fingerprint", "code_version", "chunk_size")
                              if k in meta_model}
        if self.plant.sim:
            env = getattr(self.plant, "env", None)
            if env is not None and hasattr(env, "describe"):
                extra["sim"] = env.describe()
        meta = EpisodeMeta(fps=self._policy_rate_hz(source.fps), sim=self.plant.sim,
                           object=label, object_kind=self.plant.object_kind, robot="yumi",
                           state_space=source.state_space, notes=f"vitac {extra['source']} seed={seed}", extra=extra)
        tactile = ({"codec": "jpeg", "jpeg_quality": 95} if self.config.record_tactile_codec == "jpeg"
                   else {"codec": "png"})
        return EpisodeWriter(self.episodes_dir / f"{episode_id}.hdf5", meta, flush_every=30, tactile=tactile,
                             encode_workers=1 if self.realtime else 0)

    def stop(self) -> None:
        """Controlled stop of the running trace (decelerate to rest, grasp held), or brake a
        bring-up motion; idempotent."""
        with self._lock:
            if self._state == ControllerState.MOVING:
                self._move_abort = True
                return
            run = self._run
            if run is None or self._state not in (ControllerState.RUNNING, ControllerState.STOPPING):
                return
            run.stop_requested = True
            if self._state == ControllerState.RUNNING:
                self._state = ControllerState.STOPPING

    def reset_fault(self) -> None:
        """Clear a latched fault (state FAULT -> IDLE); no-op in other states."""
        with self._lock:
            if self._state == ControllerState.FAULT:
                self._fault = None
                self._state = ControllerState.IDLE
            else:
                return
        self.bus.publish("state", state=ControllerState.IDLE.value, reason="fault reset")

    def wait(self, timeout: float | None = None) -> RunSummary | None:
        """Block until the current run has finished; its summary (None on timeout)."""
        if not self._done.wait(timeout):
            return None
        return self.last_summary

    def run_episode(self, params: TraceParams | None = None, timeout: float | None = None,
                    source: ActionSource | None = None, subscribers: Sequence[RunSubscriber] = ()) -> RunSummary:
        """``start`` then ``wait``: one whole trace (blocking).

        Raises:
            StartRefused: as :meth:`start`.
            ControllerError: the run did not finish within ``timeout`` [s] (it is stopped).
        """
        self.start(params, source, subscribers)
        summary = self.wait(timeout)
        if summary is None:
            self.stop()
            self.wait(10.0)
            raise ControllerError(f"the trace did not finish within {timeout} s (stopped)")
        return summary

    def status(self) -> ControllerStatus:
        """A snapshot for the status endpoint."""
        with self._lock:
            state, run, fault = self._state, self._run, self._fault
        if run is None:
            return ControllerStatus(state=state, fault=fault)
        if state == ControllerState.RUNNING and run.phase in (RunPhase.STOPPING, RunPhase.DONE):
            state = ControllerState.STOPPING  # the loop began a stop (completion, fault, max duration)
        if fault is None and run.fault is not None and state == ControllerState.STOPPING:
            fault = run.fault
        tel = run.telemetry
        return ControllerStatus(
            state=state, episode_id=run.episode_id, step=run.steps_taken, time_s=run.time_s,
            completion=tel.completion, contact=dict(tel.contact), tcp_speed_mps=float(tel.tcp_speed_mps),
            manipulability=dict(tel.manipulability), rates={"policy_hz": tel.policy_hz, "servo_hz": run.servo_hz},
            latencies={"inference_ms": tel.inference_ms, "e2e_ms": run.e2e_ms}, fault=fault,
            stop_reason=run.stop_reason or None)

    def subscribe(self) -> EventSubscription:
        """A new subscription to the event stream (``.get(timeout)``, ``.close()``)."""
        return self.bus.subscribe()

    def latest_views(self) -> dict[str, np.ndarray]:
        """RGB ``top`` and ``tactile`` images (the contact drawn on the tactile one)."""
        run = self._run
        if run is not None and run.views and self._state in (ControllerState.RUNNING, ControllerState.STOPPING):
            return dict(run.views)
        from vitac.runtime.contact import draw_contact

        frames = self.plant.read_frames()
        out = {}
        if frames.get("top") is not None:
            out["top"] = frames["top"].image
        if frames.get("tactile") is not None:
            img = frames["tactile"].image
            out["tactile"] = draw_contact(img, self.extractor.extract(img))
        return out

    def model_metadata(self) -> dict | None:
        """The loaded model's metadata document (None without a model or for a scripted policy)."""
        meta = getattr(self.policy, "metadata", None)
        return dict(meta) if isinstance(meta, dict) else None

    def close(self) -> None:
        """Stop any run, join the threads, release plant and inference; idempotent."""
        self.stop()
        self.wait(30.0)
        with self._lock:
            self._closed = True
        if self._executor is not None:
            self._executor.close()
            self._executor = None
        if self._servo is not None:
            self._servo.close()
            self._servo = None
        self.bus.close()
        self.plant.close()

    def _finish(self, run: TracingRun) -> None:
        """The schedule's last call for a run: the state machine takes its summary."""
        summary = run.summary
        with self._lock:
            self.last_summary = summary
            self._state = summary.state
            self._fault = summary.fault if summary.state == ControllerState.FAULT else None
        self.bus.publish("episode", episode_id=summary.episode_id, path=str(summary.path) if summary.path else None,
                         state=summary.state.value, stop_reason=summary.stop_reason,
                         outcome=(summary.outcome or {}).get("outcome"))
        self.bus.publish("state", state=summary.state.value, episode_id=summary.episode_id,
                         reason=summary.stop_reason)
        self._done.set()
