"""The tracing controller: one object the CLI and the daemon drive (docs/contracts.md "Controller").

:class:`TracingController` owns the plant (robot + cameras), the policy and the state
machine (:mod:`vitac.runtime.control.states`); each :meth:`~TracingController.start` runs
one :class:`~vitac.runtime.control.tracing_run.TracingRun` to a controlled stop and records it
as an episode file in :attr:`~TracingController.episodes_dir`.

Clock modes:

- **simulated clock** (``realtime=False``, simulator only): one thread steps the loop as
  fast as it can; the servo tick advances the simulator one period, a policy step runs
  whenever the simulated time reaches it, and inference latency is modelled
  (``sim_inference_latency_s``, or the measured wall time of each call). Deterministic for a
  seed and a modelled latency; used by tests, ``vitac trace`` and evaluation.
- **real time** (``realtime=True``): a servo thread paced on ``time.perf_counter`` deadlines
  at the servo rate streams Ruckig samples; a step thread runs the policy steps at the
  policy rate; inference runs on its own thread (:class:`ThreadedExecutor`). The process's
  GIL switch interval is lowered to 0.5 ms while a run is active so the servo thread gets
  the interpreter within a fraction of its period. ``inference_mode="sync"`` runs
  everything in one paced thread (the synchronous comparison: the loop stalls for one
  inference at every chunk boundary).

``start`` refuses (:class:`StartRefused`, with ``.reason`` and ``.state``) while a run is
active, while a fault is latched, without a model, and without tactile contact.
"""
from __future__ import annotations

import datetime as _dt
import logging
import os
import re
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.control.config import ControllerConfig, TraceParams
from vitac.runtime.control.events import EventBus, EventSubscription
from vitac.runtime.control.inference import LockstepExecutor, ThreadedExecutor, pin_thread
from vitac.runtime.control.plant import Plant
from vitac.runtime.control.states import ControllerState, ControllerStatus, Fault, FaultKind, StartRefused
from vitac.runtime.control.tracing_run import RunSummary, TracingRun
from vitac.runtime.errors import ConfigError
from vitac.runtime.policy_base import Policy

__all__ = ["TracingController"]

log = logging.getLogger(__name__)

_SWITCH_INTERVAL_S = 0.0005


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-.")[:40] or "run"


class TracingController:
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
        self.episodes_dir.mkdir(parents=True, exist_ok=True)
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
        self._threads: list[threading.Thread] = []
        self._done = threading.Event()
        self._done.set()
        self.last_summary: RunSummary | None = None
        self._executor = None
        self._servo = servo
        if servo is not None and not (realtime and self.config.servo_process and self.config.inference_mode == "async"):
            raise ConfigError("controller.servo_process", self.config.servo_process,
                              "true with inference_mode 'async' in real time when a servo process is given")
        if servo is not None and servo.owns_robot and self.config.gripper_mode != "hold":
            raise ConfigError("controller.gripper_mode", self.config.gripper_mode,
                              "'hold' when the servo process owns the robot link (no RWS calls in the servo loop)")
        self._closed = False
        self._old_switch: float | None = None

    # ------------------------------------------------------------------ helpers
    def _set_reference(self) -> None:
        ref = self.plant.tactile_reference()
        if ref is not None and hasattr(self.extractor, "set_reference"):
            self.extractor.set_reference(ref)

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
            from vitac.runtime.control.tracing_run import streamer_limits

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
    def start(self, params: TraceParams | None = None) -> str:
        """Start one trace; returns the episode id.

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
            if self._state == ControllerState.FAULT:
                f = self._fault
                raise StartRefused(f"a fault is latched ({f.kind.value}: {f.message}); call reset_fault() first",
                                   self._state)
            if self.policy is None:
                raise StartRefused("no model loaded", self._state)
            seed = self.seed + self._runs_started
            self.plant.begin(seed, params.object_label)
            self._set_reference()
            frames = self.plant.read_frames()
            tactile = frames.get("tactile")
            if tactile is None:
                raise StartRefused("no tactile image (is the tactile camera running?)", self._state)
            if self.extractor.extract(tactile.image) is None:
                raise StartRefused("no tactile contact: the sliding gripper does not feel the object", self._state)
            label = params.object_label or self.plant.object_name
            servo = self._servo_for_run()  # before the episode file: a refusal leaves nothing behind
            self._runs_started += 1
            episode_id = self._episode_id(label)
            writer = self._writer(episode_id, label, params, seed) if self.config.record else None
            run = TracingRun(episode_id=episode_id, plant=self.plant, policy=self.policy, kinematics=self.kin,
                             config=self.config, params=params, executor=self._executor_for_run(),
                             extractor=self.extractor, preprocessing=self._preprocessing(),
                             manipulability=self.manipulability, bus=self.bus, writer=writer,
                             lockstep=not self.realtime, servo=servo)
            self._run = run
            self._done.clear()
            self._state = ControllerState.RUNNING
            self._threads = self._spawn(run)
        return episode_id

    def _writer(self, episode_id: str, label: str, params: TraceParams, seed: int):
        from vitac.runtime.episode import EpisodeMeta, EpisodeWriter

        extra: dict[str, Any] = {"controller": self.config.model_dump(mode="json"),
                                 "params": params.model_dump(mode="json"), "episode_id": episode_id,
                                 "source": "deployment"}
        meta_model = self.model_metadata()
        if meta_model is not None:
            extra["model"] = {k: meta_model.get(k) for k in ("schema", "fingerprint", "code_version", "chunk_size")
                              if k in meta_model}
        if self.plant.sim:
            env = getattr(self.plant, "env", None)
            if env is not None and hasattr(env, "describe"):
                extra["sim"] = env.describe()
        meta = EpisodeMeta(fps=float(self.config.policy_rate_hz or self.policy.fps), sim=self.plant.sim,
                           object=label, object_kind=self.plant.object_kind, robot="yumi",
                           state_space=self.policy.state_space, notes=f"vitac trace seed={seed}", extra=extra)
        tactile = ({"codec": "jpeg", "jpeg_quality": 95} if self.config.record_tactile_codec == "jpeg"
                   else {"codec": "png"})
        return EpisodeWriter(self.episodes_dir / f"{episode_id}.hdf5", meta, flush_every=30, tactile=tactile,
                             encode_workers=1 if self.realtime else 0)

    def stop(self) -> None:
        """Controlled stop of the running trace (decelerate to rest, grasp held); idempotent."""
        with self._lock:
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

    def run_episode(self, params: TraceParams | None = None, timeout: float | None = None) -> RunSummary:
        """``start`` then ``wait``: one whole trace (blocking).

        Raises:
            StartRefused: as :meth:`start`.
            ControllerError: the run did not finish within ``timeout`` [s] (it is stopped).
        """
        self.start(params)
        summary = self.wait(timeout)
        if summary is None:
            from vitac.runtime.errors import ControllerError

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
        if state == ControllerState.RUNNING and run.phase in ("stopping", "done"):
            state = ControllerState.STOPPING  # the loop began a stop (completion, fault, max duration)
        if fault is None and run.fault is not None and state == ControllerState.STOPPING:
            fault = run.fault
        tel = run.telemetry
        servo_hz = tel["servo_hz"]
        return ControllerStatus(
            state=state, episode_id=run.episode_id, step=run.steps_taken, time_s=run.time_s,
            completion=tel["completion"], contact=dict(tel["contact"]), tcp_speed_mps=float(tel["tcp_speed_mps"]),
            manipulability=dict(tel["manipulability"]), rates={"policy_hz": tel["policy_hz"], "servo_hz": servo_hz},
            latencies={"inference_ms": tel["inference_ms"], "e2e_ms": tel["e2e_ms"]}, fault=fault,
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

    # ------------------------------------------------------------------ threads
    def _spawn(self, run: TracingRun) -> list[threading.Thread]:
        run.stop_requested = False
        if not self.realtime:
            targets = [("vitac-lockstep", self._loop_single, (run, False))]
        elif self.config.inference_mode == "sync":
            targets = [("vitac-sync-loop", self._loop_single, (run, True))]
        else:
            run.servo_started = threading.Event()
            servo = (("vitac-plant", self._loop_plant, (run,)) if run.remote
                     else ("vitac-servo", self._loop_servo, (run,)))
            targets = [servo, ("vitac-steps", self._loop_steps, (run,))]
        if self.realtime:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(_SWITCH_INTERVAL_S)
        threads = [threading.Thread(target=fn, args=args, name=name, daemon=True) for name, fn, args in targets]
        for t in threads:
            t.start()
        return threads

    def _check_stop_request(self, run: TracingRun) -> None:
        if getattr(run, "stop_requested", False) and run.phase in ("priming", "running"):
            with run.lock:
                run.request_stop("stop", ControllerState.STOPPED, "stop requested")

    def _begin(self, run: TracingRun) -> bool:
        try:
            run.begin()
            return True
        except Exception as exc:  # a fault before the first tick: nothing moved
            fault = getattr(exc, "fault", None) or Fault(FaultKind.INTERNAL, f"{type(exc).__name__}: {exc}")
            run.trip(fault)
            run.phase = "done"
            return False

    def _loop_single(self, run: TracingRun, paced: bool) -> None:
        """Lockstep (paced=False) or the synchronous real-time loop (paced=True)."""
        if paced:
            pin_thread(self.config.servo_cpus)
        try:
            if self._begin(run):
                clock = time.perf_counter if paced else run.plant.now
                next_tick = time.perf_counter()
                while not run.done:
                    self._check_stop_request(run)
                    if run.policy_due(run.plant.now()):
                        run.policy_step(run.plant.now())
                    run.servo_tick(clock())
                    if paced:
                        next_tick += run.period
                        delay = next_tick - time.perf_counter()
                        if delay > 0:
                            time.sleep(delay)
                        elif delay < -run.period:
                            next_tick = time.perf_counter()
        except Exception as exc:  # never leave the state machine hanging
            log.exception("tracing loop crashed")
            run.trip(Fault(FaultKind.INTERNAL, f"loop crashed: {type(exc).__name__}: {exc}"))
        finally:
            self._finish(run)

    def _servo_side(self, run: TracingRun, what: str, loop) -> None:
        """Begin the run, run ``loop(run)`` until it is done, then finish it (any crash is a fault)."""
        try:
            if not self._begin(run):
                return
            run.servo_started.set()
            loop(run)
        except Exception as exc:
            log.exception("%s crashed", what)
            run.trip(Fault(FaultKind.INTERNAL, f"{what} crashed: {type(exc).__name__}: {exc}"))
            run.phase = "done"
        finally:
            run.servo_started.set()
            for t in self._threads:
                if t is not threading.current_thread():
                    t.join(timeout=30.0)
            self._finish(run)

    def _loop_servo(self, run: TracingRun) -> None:
        """Real-time servo thread: Ruckig sample and command every period on perf_counter deadlines."""
        pin_thread(self.config.servo_cpus)
        self._servo_side(run, "servo thread", self._servo_ticks)

    def _servo_ticks(self, run: TracingRun) -> None:
        next_tick = time.perf_counter()
        while not run.done:
            self._check_stop_request(run)
            with run.lock:
                run.servo_tick(time.perf_counter())
            next_tick += run.period
            delay = next_tick - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -run.period:
                next_tick = time.perf_counter()  # fell behind: re-anchor (counted as a miss)

    def _other_cpus(self) -> list[int] | None:
        """Servo-process mode: every CPU but the servo process's (None when that leaves none)."""
        if not self.config.servo_cpus or not hasattr(os, "sched_getaffinity"):
            return None
        others = sorted(os.sched_getaffinity(0) - set(self.config.servo_cpus))
        return others or None

    def _loop_plant(self, run: TracingRun) -> None:
        """Servo-process mode: forward the child's command rows to the robot every ~2 ms."""
        # Off the servo CPU: on a kernel without PREEMPT_RT a long syscall of this process on
        # that CPU (an HDF5 write) would delay the servo process's wake-up.
        pin_thread(self._other_cpus())
        self._servo_side(run, "plant thread", self._plant_rows)

    def _plant_rows(self, run: TracingRun) -> None:
        while not run.done:
            self._check_stop_request(run)
            rows = run.streamer.read_new()
            if rows:
                with run.lock:
                    run.servo_rows(rows)
            elif not run.streamer.alive:
                run.trip(Fault(FaultKind.LINK_LOST, "the servo process died"))
                run.phase = "done"
                return
            time.sleep(0.002)

    def _loop_steps(self, run: TracingRun) -> None:
        """Real-time step thread: a policy step whenever one is due on the plant clock."""
        # with the servo process the servo CPU is the child's alone
        pin_thread(self._other_cpus() if run.remote else self.config.servo_cpus)
        run.servo_started.wait(30.0)
        try:
            while not run.done:
                now = run.plant.now()
                if run.phase == "priming":
                    run.policy_step(now)
                    if run.phase == "priming" and self._executor is not None:
                        self._executor.wait(0.05)
                    continue
                if run.phase != "running":
                    time.sleep(0.005)
                    continue
                wait = run.next_step_time - now
                if wait > 0:
                    time.sleep(min(wait, 0.05))
                    continue
                run.policy_step(now)
        except Exception as exc:
            log.exception("step thread crashed")
            with run.lock:
                run.trip(Fault(FaultKind.INTERNAL, f"step thread crashed: {type(exc).__name__}: {exc}"))

    def _finish(self, run: TracingRun) -> None:
        summary = run.finish()
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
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
