"""One trace: observe -> infer -> act at the policy rate (30 Hz), stream -> command at the servo rate (250 Hz).

:class:`TracingRun` owns only its loop; *who* calls it when lives in
:mod:`~vitac.runtime.control.schedules` (one thread on the simulated clock, one paced thread,
or a servo thread / servo process beside a step thread), *where the actions come from* is an
:class:`~vitac.runtime.control.action_source.ActionSource`, and *who watches* are
:class:`~vitac.runtime.control.subscribers.RunSubscriber` s receiving one typed
:class:`~vitac.runtime.control.step_record.StepRecord` per step.

Policy step ``t`` (DESIGN.md "Runtime loop"):

1. **observe** — robot state -> safety (link, joint limits) -> frames -> safety (stale,
   frozen) -> tactile contact -> the state vector in the source's space -> (sim) truth;
   then safety (contact lost for N frames);
2. **infer** — the source's action for ``t`` (the policy source collects finished chunks,
   requests the next one early, compensates latency; a synchronous source blocks with the
   arm held);
3. **act** — completion stop rule -> speed clamp + IK
   (:class:`~vitac.runtime.control.action_to_joints.ActionToJoints`) -> manipulability
   warning/floor -> Ruckig target with feed-forward; then the step's record is published.

Servo tick: Ruckig sample -> ``robot.command_joints`` -> the plant advances (sim) -> deadline
bookkeeping -> end-to-end latency of a new chunk's first command -> at rest after a stop:
the run is done and :meth:`TracingRun.finish` closes the episode with its outcome.

Why one module of ~490 lines: the policy-rate half and the servo-rate half share one
state machine (the phase, the streamer and the lock that guards them, the stop and fault
path); split over two files, each half would reach into the other's state.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.control.action_source import ActionSource, SourceStep
from vitac.runtime.control.action_to_joints import ActionToJoints
from vitac.runtime.control.completion_stop import CompletionStop, stop_rule_for_run
from vitac.runtime.control.config import ControllerConfig, TraceParams
from vitac.runtime.control.episode_recorder import EpisodeRecorder
from vitac.runtime.control.latency import EndToEndLatency
from vitac.runtime.control.plant import Plant
from vitac.runtime.control.safety import DeadlineMonitor, SafetyMonitor
from vitac.runtime.control.servo_process import ServoProcess, ServoRecord
from vitac.runtime.control.states import ControllerFault, ControllerState, Fault, FaultKind
from vitac.runtime.control.step_record import Observation, RunEvent, RunPhase, RunSummary, StepRecord
from vitac.runtime.control.streaming import JointStreamer, streamer_limits
from vitac.runtime.control.subscribers import RunSubscriber, RunTelemetry, TelemetryTracker
from vitac.runtime.control.truth_tracker import SimTruthTracker
from vitac.runtime.errors import ControllerError, VitacError
from vitac.runtime.kinematics import ManipulabilityMonitor, YumiKinematics
from vitac.runtime.spaces import cartesian_vector, joint_vector

__all__ = ["TracingRun", "RunSummary"]

log = logging.getLogger(__name__)

#: A stop is over when the command is at rest and every measured joint is slower than this [rad/s] ...
REST_VELOCITY_RADPS = 0.01
#: ... or this long after the command came to rest [s] (a robot that reports noisy velocities).
SETTLE_TIMEOUT_S = 1.0


class TracingRun:
    """The state of one trace.

    Args:
        episode_id: id of the episode (file stem).
        plant: robot + cameras + clock.
        source: where the actions come from.
        kinematics: the robot's kinematics.
        config: controller settings.
        params: per-trace overrides.
        extractor: the tactile contact extractor (None = no contact check).
        manipulability: the Yoshikawa monitor (None = no check).
        events: the event-stream subscriber (first to hear of every event).
        recorder: the episode recorder (None = not recorded).
        lockstep: simulated clock (True) or wall clock (False).
        servo: a started :class:`~vitac.runtime.control.servo_process.ServoProcess` that
            streams in its own process (its rows come in through :meth:`servo_rows`), or None:
            this run owns a :class:`~vitac.runtime.control.streaming.JointStreamer` ticked by
            :meth:`servo_tick`.
        subscribers: further subscribers (after the recorder, the telemetry and the truth tracker).
    """

    def __init__(self, *, episode_id: str, plant: Plant, source: ActionSource, kinematics: YumiKinematics,
                 config: ControllerConfig, params: TraceParams, extractor: ContactExtractor | None,
                 manipulability: ManipulabilityMonitor | None, events: RunSubscriber,
                 recorder: EpisodeRecorder | None, lockstep: bool, servo: ServoProcess | None = None,
                 subscribers: Sequence[RunSubscriber] = ()):
        self.episode_id, self.plant, self.source, self.kin = episode_id, plant, source, kinematics
        self.config, self.params, self.extractor, self.lockstep = config, params, extractor, lockstep
        self.fps = float(config.policy_rate_hz or source.fps)
        self.dt_s = 1.0 / self.fps
        self.period_s = config.servo_period_s
        self.sync = config.inference_mode == "sync"
        rule, _ = stop_rule_for_run(config, getattr(source, "stop_rule", None), params.completion_threshold)
        self.threshold = rule["completion_threshold"]
        self.max_duration_s = params.max_duration_s or config.max_duration_s
        self.remote = servo is not None
        self.streamer: JointStreamer | ServoProcess = (servo if servo is not None
                                                       else JointStreamer(**streamer_limits(kinematics, config)))
        self.mapper = ActionToJoints(kinematics, source.state_space, self.dt_s, config)
        self.completion_rule = CompletionStop(self.threshold, config.completion_steps, rule["tactile_end_gate"],
                                              rule["tactile_end_margin"])
        self.safety = SafetyMonitor(config, kinematics.lower, kinematics.upper, manipulability)
        self.deadlines = DeadlineMonitor(self.period_s, config)
        self.recorder = recorder
        self.tracker = TelemetryTracker(config.max_tcp_speed_mps)
        self.truth = SimTruthTracker() if plant.sim else None
        self._subscribers = [s for s in (events, recorder, self.tracker, self.truth, *subscribers) if s is not None]
        # run state
        self.lock = threading.RLock()     # streamer and phase, shared by the servo and step threads
        self.stop_requested = False
        self.phase = RunPhase.PRIMING
        self.final_state = ControllerState.STOPPED
        self.stop_reason = ""
        self.fault: Fault | None = None
        self.step = 0
        self.steps_taken = 0
        self.t0: float | None = None
        self.next_step_time = -math.inf
        self.summary: RunSummary | None = None
        self._end_time_s: float | None = None
        self._prime_obs: Observation | None = None
        self._unrecorded: StepRecord | None = None   # the current step's record until it is published
        self._pending_compute: tuple[float, ...] = ()
        self._disarm_next_tick = False
        self._settle_ticks = 0
        # servo-side figures (status and timing)
        self.servo_hz: float | None = None
        self.latency = EndToEndLatency()
        self._ticks = 0
        self._rate_mark: float | None = None

    # ------------------------------------------------------------------ views
    @property
    def time_s(self) -> float:
        """Run time since the first action [s] (0 while priming; frozen once the run has finished)."""
        if self._end_time_s is not None:
            return self._end_time_s
        return 0.0 if self.t0 is None else max(0.0, self.plant.now() - self.t0)

    @property
    def done(self) -> bool:
        return self.phase is RunPhase.DONE

    @property
    def e2e_ms(self) -> float | None:
        """The newest frame-to-command latency [ms]."""
        return self.latency.last_ms

    @property
    def telemetry(self) -> RunTelemetry:
        """The newest step figures (status endpoint)."""
        return self.tracker.telemetry

    @property
    def views(self) -> dict[str, np.ndarray]:
        """The newest top image and tactile image with the contact drawn."""
        return self.tracker.views

    # ------------------------------------------------------------------ publishing
    def event(self, kind: str, message: str, **data: Any) -> None:
        """Publish an event now (to the event stream, the episode, every subscriber)."""
        self._emit(RunEvent(kind, message, self.time_s, data))

    def _emit(self, event: RunEvent) -> None:
        for sub in self._subscribers:
            sub.on_event(event)

    def _publish(self, record: StepRecord) -> None:
        """Hand the step's record to every subscriber (a recorder failure raises ControllerFault)."""
        self._unrecorded = None
        record = dataclasses.replace(record, max_servo_gap_s=self.deadlines.max_gap,
                                     compute_s=self._pending_compute + record.compute_s)
        self._pending_compute = ()
        for sub in self._subscribers:
            sub.on_step(record)

    def _publish_faulted(self) -> None:
        """A step that faulted after observing still leaves its observation (and its
        manipulability verdict) in the episode."""
        pending, self._unrecorded = self._unrecorded, None
        if pending is None or not pending.observation.complete:
            return
        try:
            self._publish(StepRecord(pending.observation, manipulability=pending.manipulability, faulted=True))
        except (ControllerFault, VitacError) as exc:
            log.warning("episode %s: the faulted step was not recorded: %s", self.episode_id, exc)

    # ------------------------------------------------------------------ begin
    def begin(self) -> None:
        """Start from the measured state, at rest (called by the loop thread before ticking)."""
        state = self.plant.robot.read_state()
        self.safety.check_robot(state, 0.0)
        self.streamer.reset(np.asarray(state.joint_positions, float))
        if self.remote:
            self.streamer.resume()
        self.mapper.reset(state.joint_positions, state.gripper)
        self.safety.reset()
        self.source.begin()
        self.completion_rule.reset()
        self.deadlines.reset()
        self.event("state", "running", state=ControllerState.RUNNING.value)

    # ------------------------------------------------------------------ the policy step
    def policy_due(self, now: float) -> bool:
        if self.phase is RunPhase.PRIMING:
            return True
        return self.phase is RunPhase.RUNNING and now >= self.next_step_time - 1e-9

    def policy_step(self, now: float) -> None:
        """One policy step at clock ``now`` [s]; a fault trips a controlled stop."""
        try:
            if self.phase is RunPhase.PRIMING:
                if not self._prime(now):
                    return
                now = self.plant.now()
            if self.phase is RunPhase.RUNNING:
                self._step(now)
        except ControllerFault as exc:
            self.trip(exc.fault)
            self._publish_faulted()
        except VitacError as exc:
            self.trip(Fault(FaultKind.INTERNAL, f"{type(exc).__name__}: {exc}", self.time_s))
            self._publish_faulted()

    def _prime(self, now: float) -> bool:
        """The source's first answer with the arm at rest (observed once); True once the run clock started."""
        if self._prime_obs is None:
            self._prime_obs = self._observe(0, now, contact=False)
        answer = self.source.prime(dataclasses.replace(self._prime_obs, now=now))
        self._pending_compute += answer.compute_s
        if not answer.ready:
            for ev in answer.events:  # e.g. a leader that does not agree with the follower yet
                self._emit(ev)
            return False
        if answer.blocked_s is not None:
            if self.lockstep:
                self._stall(answer.blocked_s)
            self._disarm_next_tick = True
        self.t0 = self.plant.now()
        self.next_step_time = self.t0
        self.phase = RunPhase.RUNNING
        for ev in answer.events:
            self._emit(ev)
        return True

    def _step(self, now: float) -> None:
        t = self.steps_taken if self.sync else max(self.step, int(math.floor((now - self.t0) / self.dt_s + 1e-9)))
        self.step = t
        if now - self.t0 >= self.max_duration_s:
            self.request_stop("max_duration", ControllerState.STOPPED,
                              f"maximum duration {self.max_duration_s:g} s reached")
            return
        obs = self._observe(t, now)
        self.safety.check_contact(obs.contact is not None, obs.time_s)
        answer = self._infer(obs)
        if self._act(obs, answer):
            self.steps_taken += 1
            self.next_step_time = (max(self.next_step_time + self.dt_s, self.plant.now()) if self.sync
                                   else self.t0 + (t + 1) * self.dt_s)

    def _observe(self, t: int, now: float, contact: bool = True) -> Observation:
        """Robot state and frames, checked; the contact, the state vector and the truth."""
        time_s = 0.0 if self.t0 is None else now - self.t0
        state = self.plant.robot.read_state()
        self.safety.check_robot(state, self.time_s)
        frames = self.plant.read_frames()
        self.safety.check_frames(frames, now, self.time_s)
        found = free_end = None
        if contact and self.extractor is not None:  # the end only where the stop rule looks for it
            found, free_end = (self.extractor.extract_with_free_end(frames["tactile"].image)
                               if self.completion_rule.tactile_end_gate is not None else
                               (self.extractor.extract(frames["tactile"].image), None))
        if self.source.state_space == "joint":
            state_vec = joint_vector(state.joint_positions, state.gripper)
        else:
            state_vec = cartesian_vector(self.kin.ee_pose(state.joint_positions), state.gripper)
        truth = self.plant.truth() if (contact and self.plant.sim) else None
        obs = Observation(t, now, time_s, state, frames, state_vec, found, truth, free_end)
        frame_age = max(0.0, now - min(frames["top"].timestamp, frames["tactile"].timestamp))
        self.latency.note_frame(t, time.perf_counter() - frame_age)
        self._unrecorded = StepRecord(obs)
        return obs

    def _infer(self, obs: Observation) -> SourceStep:
        """The source's answer; a synchronous one held the arm while it ran."""
        answer = self.source.act(obs)
        self._pending_compute += answer.compute_s
        for ev in answer.events:
            self._emit(ev)
        if answer.blocked_s is not None:
            if self.lockstep:
                self._stall(answer.blocked_s)
            self.streamer.reset(self.streamer.position)  # the arm was held during the wait
            self.mapper.hold_current(self.streamer.position)
            self._disarm_next_tick = True
        return answer

    def _act(self, obs: Observation, answer: SourceStep) -> bool:
        """Stop on completion, or map the action to a joint target and stream it; False if the run stopped."""
        sa = answer.action
        if sa is None:  # starved: bring the arm to rest and plan the next step from there
            with self.lock:
                self.streamer.stop()
                held = self.streamer.position
            self.mapper.hold_current(held)
            self._publish(StepRecord(obs))
            return True
        self._unrecorded = StepRecord(obs, sa)
        if sa.new_chunk and sa.step > 0 and sa.chunk is not None:
            observed = sa.chunk.observed_step if sa.chunk.observed_step >= 0 else sa.chunk.step
            self.latency.arm(observed, sa.chunk.frame_time, self.streamer.serial if self.remote else -1)
        stop_completion = sa.stop_completion if math.isfinite(sa.stop_completion) else sa.completion
        rule = self.completion_rule
        if stop_completion is not None and rule.update(stop_completion, obs.free_end):
            self.event("completion", rule.describe(stop_completion, obs.free_end), value=stop_completion,
                       step=obs.step, chunk_step=sa.stop_chunk_step, rule=rule.reason)
            self._publish(StepRecord(obs, sa, completion_stop=True))
            self.request_stop(rule.reason, ControllerState.COMPLETED, "trace complete")
            return False
        target = self.mapper.map(sa.action, sa.next_action)
        verdict = self.safety.check_manipulability(target.q, obs.time_s)
        if verdict is not None:
            self._unrecorded = StepRecord(obs, sa, manipulability=verdict)
            for arm in verdict.new_warning:
                self.event("warning", f"{arm} arm near a singularity: manipulability {verdict.w[arm]:.3g} is "
                           f"{verdict.ratio[arm]:.2f} of its maximum (alert below "
                           f"{self.config.manipulability_lambda_w:g})", warning="manipulability", arm=arm,
                           ratio=verdict.ratio[arm])
            if verdict.fault is not None:
                raise ControllerFault(verdict.fault)
        if self.config.gripper_mode == "policy":
            self.plant.robot.command_grippers(target.gripper)
        with self.lock:
            if self.phase is RunPhase.RUNNING:
                self.streamer.set_target(target.q, target.velocity, arrival_s=self.dt_s)
        self._publish(StepRecord(obs, sa, target, verdict))
        return True

    def _stall(self, seconds: float) -> None:
        """Simulated clock: the world goes on for ``seconds`` [s] while the robot holds (no commands)."""
        hold = self.streamer.position
        self.plant.robot.command_joints(hold, np.zeros_like(hold))
        for _ in range(int(math.ceil(seconds / self.period_s - 1e-9))):
            self.plant.advance()

    # ------------------------------------------------------------------ the servo tick
    def servo_tick(self, tick_time: float) -> None:
        """One servo period: stream, command, advance; ``tick_time`` is the deadline clock [s]."""
        try:
            sample = self.streamer.update()
        except VitacError as exc:
            self._link_lost(exc)
            return
        self._command(sample.position, sample.velocity, tick_time, self.streamer.at_rest)

    def servo_rows(self, rows: Sequence[ServoRecord]) -> None:
        """Servo-process mode: command and bookkeep every row the child produced (oldest first).

        The rows' timestamps are the child's command times, so the deadline bookkeeping and
        the bench measure the child's stream, not this thread's.
        """
        for row in rows:
            if self.phase is RunPhase.DONE:
                return
            if not row.link_ok:
                why = self.streamer.failure()
                self._link_lost(ControllerError("the servo process lost the robot link" + (f": {why}" if why else "")))
                return
            self._command(row.position, row.velocity, row.time_s,
                          row.at_rest and row.serial == self.streamer.serial, row.serial)

    def _link_lost(self, exc: Exception) -> None:
        # No command reaches the robot: its own controller stops it (EGM's communication
        # timeout); the run ends here with the fault recorded.
        self.trip(Fault(FaultKind.LINK_LOST, f"cannot command the robot: {exc}", self.time_s))
        self.phase = RunPhase.DONE

    def _command(self, position: np.ndarray, velocity: np.ndarray, tick_time: float, at_rest: bool,
                 serial: int | None = None) -> None:
        if not (self.remote and self.streamer.owns_robot):  # else the servo process sent it
            try:
                self.plant.robot.command_joints(position, velocity)
            except VitacError as exc:
                self._link_lost(exc)
                return
        self.plant.advance()
        self._ticks += 1
        if self._ticks % 125 == 0:
            if self._rate_mark is not None and tick_time > self._rate_mark:
                self.servo_hz = 125.0 / (tick_time - self._rate_mark)
            self._rate_mark = tick_time
        armed = self.phase is RunPhase.RUNNING and not self._disarm_next_tick
        self._disarm_next_tick = False
        try:
            self.deadlines.tick(tick_time, self.time_s, armed=armed)
        except ControllerFault as exc:
            self.trip(exc.fault)
        self.latency.on_command(self.plant.now(), tick_time if serial is not None else time.perf_counter(), serial)
        if self.phase is RunPhase.STOPPING and at_rest:
            self._settle_ticks += 1
            measured = np.abs(np.asarray(self.plant.robot.read_state().joint_velocities, float)).max()
            if measured < REST_VELOCITY_RADPS or self._settle_ticks * self.period_s >= SETTLE_TIMEOUT_S:
                self.phase = RunPhase.DONE

    # ------------------------------------------------------------------ stopping
    def trip(self, fault: Fault) -> None:
        """A fault: controlled stop, the fault recorded (first one wins)."""
        with self.lock:
            if self.phase in (RunPhase.STOPPING, RunPhase.DONE) or self.fault is not None:
                return
            self.fault = fault
        if not fault.time_s:
            fault = dataclasses.replace(fault, time_s=self.time_s)
            self.fault = fault
        log.warning("episode %s: fault %s: %s", self.episode_id, fault.kind.value, fault.message)
        self.event("fault", fault.message, fault_kind=fault.kind.value, **fault.data)
        self.request_stop(fault.kind.value, ControllerState.FAULT, fault.message)

    def request_stop(self, reason: str, final_state: ControllerState, message: str = "") -> None:
        """Begin the controlled stop (Ruckig to rest, grasp held); idempotent."""
        with self.lock:
            if self.phase in (RunPhase.STOPPING, RunPhase.DONE):
                return
            self.stop_reason, self.final_state = reason, final_state
            self.phase = RunPhase.STOPPING
            self.streamer.stop()
        self.event("state", f"stopping: {message or reason}", state=ControllerState.STOPPING.value, reason=reason)

    # ------------------------------------------------------------------ finish
    def timing(self) -> dict[str, Any]:
        """Servo, inference and end-to-end figures of the run (stored in the episode's outcome)."""
        periods = np.asarray(self.deadlines.periods, float)
        out: dict[str, Any] = {"servo_ticks": int(periods.size + 1), "missed_deadlines": self.deadlines.missed,
                               "max_servo_gap_ms": self.deadlines.max_gap * 1e3, **self.source.timing()}
        if periods.size:
            out["servo_period_p50_ms"] = float(np.median(periods) * 1e3)
            out["servo_period_p99_ms"] = float(np.percentile(periods, 99) * 1e3)
        if self.remote:  # where the stream came from: pid, SCHED_FIFO, pinned, memory locked
            out["servo_process"] = {**self.streamer.info, "lost_rows": self.streamer.lost_rows}
        else:  # the per-tick guards: scaled (TCP speed cap) and clipped (joint range) ticks
            out["stream_guard"] = self.streamer.stats.to_dict()
        if self.latency.samples_s:
            out["e2e_ms_median"] = float(np.median(self.latency.samples_s) * 1e3)
        return out

    def outcome(self) -> dict[str, Any]:
        """Outcome fields: from ground truth in sim (paper IV-D), to be labelled on hardware."""
        base = {"stop_reason": self.stop_reason, "state": self.final_state.value,
                "fault": None if self.fault is None else self.fault.to_dict(),
                "duration_s": self.time_s, "steps": self.steps_taken,
                "predicted_completion": self.telemetry.completion}
        if self.truth is None:
            base.update({"outcome": None, "labelled": False, "source": "robot (label it afterwards)"})
            return base
        base.update(self.truth.outcome(self.plant.truth(), self.time_s))
        base.update({"object": self.plant.object_name, "seed": getattr(self.plant, "seed", None)})
        return base

    def finish(self) -> RunSummary:
        """Close the episode with its outcome; returns the summary (idempotent)."""
        if self.summary is not None:
            return self.summary
        self._end_time_s = self.time_s
        if self.remote:
            try:
                self.streamer.pause()
            except VitacError as exc:
                log.warning("episode %s: servo process: %s", self.episode_id, exc)
        outcome = None
        try:
            outcome = self.outcome()
        except Exception as exc:  # an outcome must never keep the episode from closing
            log.warning("episode %s: outcome not computed: %s", self.episode_id, exc)
        timing = self.timing()
        path = None if self.recorder is None else self.recorder.close(outcome, timing)
        self.summary = RunSummary(self.episode_id, path, self.final_state, self.stop_reason, self.fault,
                                  self.steps_taken, self.time_s, outcome, timing)
        return self.summary
