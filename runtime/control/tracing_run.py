"""One trace: the policy step (30 Hz) and the servo tick (250 Hz) of the on-robot loop.

:class:`TracingRun` holds everything one run needs and nothing about threads: the
controller (:mod:`vitac.runtime.control.tracing_controller`) calls :meth:`TracingRun.policy_step`
when a policy step is due and :meth:`TracingRun.servo_tick` every servo period, either in
one thread on the simulated clock (lockstep, deterministic, faster than real time), in one
paced thread (the synchronous comparison), or in a servo thread and a step thread (real
time, with inference on a third).

Policy step ``t`` (DESIGN.md "Runtime loop"):
robot state -> safety (link, joint limits) -> frames -> safety (stale/frozen) -> contact
-> safety (contact lost for N frames) -> policy state vector -> finished inferences (checked
for errors and non-finite values) -> request the next chunk when due (async) or infer
inline (sync) -> the action for ``t`` (latency compensated) -> completion stop rule ->
speed clamp + IK (:class:`~vitac.runtime.control.action_to_joints.ActionToJoints`) ->
manipulability warning/floor -> Ruckig target with feed-forward -> record the frame.

Servo tick: Ruckig sample -> ``robot.command_joints`` -> the plant advances (sim) -> deadline
bookkeeping -> end-to-end latency of a new chunk's first command -> at rest after a stop:
the run is finished (outcome, episode file closed).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.control.action_to_joints import ActionToJoints, JointTarget
from vitac.runtime.control.chunk_runner import ChunkRunner
from vitac.runtime.control.completion_stop import CompletionStop
from vitac.runtime.control.config import ControllerConfig, TraceParams
from vitac.runtime.control.events import EventBus
from vitac.runtime.control.inference import InferenceExecutor, InferenceRequest, InferenceResult
from vitac.runtime.control.plant import Plant
from vitac.runtime.control.safety import DeadlineMonitor, SafetyMonitor
from vitac.runtime.control.states import ControllerFault, ControllerState, Fault, FaultKind
from vitac.runtime.control.streaming import JointStreamer
from vitac.runtime.errors import ControllerError, VitacError
from vitac.runtime.policy_base import Policy
from vitac.runtime.spaces import cartesian_vector, joint_vector
from vitac.runtime.transforms import canonical_quaternion

__all__ = ["TracingRun", "RunSummary", "build_streamer", "streamer_limits"]

log = logging.getLogger(__name__)

#: A stop is over when the command is at rest and every measured joint is slower than this [rad/s] ...
REST_VELOCITY = 0.01
#: ... or this long after the command came to rest [s] (a robot that reports noisy velocities).
SETTLE_TIMEOUT_S = 1.0


def streamer_limits(kinematics, config: ControllerConfig) -> dict[str, Any]:
    """The streamer's limits: the robot description's joint speeds scaled by
    ``velocity_scale``, the config's acceleration and jerk, and the joint limits less
    ``joint_limit_margin``."""
    margin = config.joint_limit_margin
    return {"period": config.servo_period, "max_velocity": kinematics.velocity_limit * config.velocity_scale,
            "max_acceleration": config.max_joint_acceleration, "max_jerk": config.max_joint_jerk,
            "lower": kinematics.lower + margin, "upper": kinematics.upper - margin}


def build_streamer(kinematics, config: ControllerConfig) -> JointStreamer:
    """The in-process streamer of a run (lockstep, sync, or the servo thread)."""
    return JointStreamer(**streamer_limits(kinematics, config))


@dataclasses.dataclass(frozen=True)
class RunSummary:
    """How a run ended.

    Attributes:
        episode_id: the episode's id (file stem).
        path: the episode file, None when recording is off.
        state: COMPLETED, STOPPED or FAULT.
        stop_reason: ``completion``, ``stop``, ``max_duration`` or the fault kind.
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


def _finite_output(result: InferenceResult) -> str | None:
    out = result.output
    a, c = np.asarray(out.actions, dtype=float), np.asarray(out.completion, dtype=float)
    if a.ndim != 2 or a.shape[1] != 16 or c.shape != (a.shape[0],):
        return f"policy output shapes actions {a.shape}, completion {c.shape}; expected (k, 16) and (k,)"
    if not np.all(np.isfinite(a)) or not np.all(np.isfinite(c)):
        return (f"policy output has non-finite values ({int((~np.isfinite(a)).sum())} in actions, "
                f"{int((~np.isfinite(c)).sum())} in completion)")
    return None


class TracingRun:
    """The state of one trace.

    Args:
        episode_id: id of the episode (file stem).
        plant: robot + cameras + clock.
        policy: the policy.
        kinematics: :class:`~vitac.runtime.kinematics.YumiKinematics`.
        config: controller settings.
        params: per-trace overrides.
        executor: async inference executor (None in sync mode).
        extractor: :class:`~vitac.runtime.contact.ContactExtractor` for the contact check.
        preprocessing: camera -> object with ``apply(image)`` (the model's crop/resize), or {}.
        manipulability: a ManipulabilityMonitor or None.
        bus: event fan-out.
        writer: an :class:`~vitac.runtime.episode.EpisodeWriter` or None.
        lockstep: simulated clock (True) or wall clock (False) for the deadline bookkeeping.
        servo: a started :class:`~vitac.runtime.control.servo_process.ServoProcess` that
            streams in its own process (real time; the controller's plant thread then feeds
            its rows to :meth:`servo_rows`), or None: this run owns a
            :class:`~vitac.runtime.control.streaming.JointStreamer` ticked by :meth:`servo_tick`.
    """

    def __init__(self, *, episode_id: str, plant: Plant, policy: Policy, kinematics, config: ControllerConfig,
                 params: TraceParams, executor: InferenceExecutor | None, extractor, preprocessing: dict,
                 manipulability, bus: EventBus, writer, lockstep: bool, servo=None):
        self.episode_id, self.plant, self.policy, self.kin = episode_id, plant, policy, kinematics
        self.config, self.params, self.bus, self.writer, self.lockstep = config, params, bus, writer, lockstep
        self.extractor, self.preprocessing = extractor, preprocessing
        self.fps = float(config.policy_rate_hz or policy.fps)
        self.dt = 1.0 / self.fps
        self.period = config.servo_period
        self.sync = config.inference_mode == "sync"
        self.threshold = params.completion_threshold or config.completion_threshold
        self.max_duration_s = params.max_duration_s or config.max_duration_s
        self.remote = servo is not None
        self.streamer = servo if servo is not None else build_streamer(kinematics, config)
        self.mapper = ActionToJoints(kinematics, policy.state_space, self.dt, config)
        self.runner = ChunkRunner(policy, None if self.sync else executor, self.fps, config.n_action_steps,
                                  config.temporal_ensembling, config.ensembling_coefficient,
                                  config.latency_margin_steps, config.latency_prior_s)
        self.executor = executor
        self.completion_rule = CompletionStop(self.threshold, config.completion_steps)
        self.safety = SafetyMonitor(config, kinematics.lower, kinematics.upper, manipulability)
        self.deadlines = DeadlineMonitor(self.period, config)
        # run state
        self.lock = threading.RLock()     # streamer and phase, shared by the servo and step threads
        self.stop_requested = False
        self.phase = "priming"            # priming -> running -> stopping -> done
        self.final_state = ControllerState.STOPPED
        self.stop_reason = ""
        self.fault: Fault | None = None
        self.step = 0
        self.steps_taken = 0
        self.t0: float | None = None
        self.next_step_time = -math.inf
        self.stopped_at: float | None = None
        self._disarm_next_tick = False
        self._settle_ticks = 0
        self._ticks = 0
        self._rate_mark: float | None = None
        self._e2e_frame_time: float | None = None
        self._prime_submitted = False
        self._last_frames: dict[str, Any] = {}
        self._last_obs: tuple | None = None     # (RobotState, frames) of the newest observation
        self._recorded_obs: tuple | None = None
        self._last_ts: float | None = None
        self.summary: RunSummary | None = None
        self._end_time_s: float | None = None
        # telemetry (read by status())
        self.telemetry: dict[str, Any] = {"completion": None, "contact": {"present": False, "u": None, "v": None,
                                                                        "offset_px": None},
                                          "tcp_speed_mps": 0.0, "manipulability": {"left": None, "right": None},
                                          "inference_ms": None, "e2e_ms": None, "policy_hz": None, "servo_hz": None}
        self.views: dict[str, np.ndarray] = {}
        self.e2e_samples: list[float] = []        # plant clock [s]
        self.e2e_wall_samples: list[float] = []   # wall clock [s]
        self._frame_wall: dict[int, float] = {}
        self._e2e_wall_start: float | None = None
        self._e2e_after_serial = -1   # servo process: the first row past this serial used the chunk
        self.inference_samples: list[float] = []
        self._policy_times: list[float] = []
        # sim outcome tracking
        self._max_arc = 0.0
        self._lost_at: float | None = None

    # ------------------------------------------------------------------ helpers
    @property
    def time_s(self) -> float:
        """Run time since the first action [s] (0 while priming; frozen once the run has finished)."""
        if self._end_time_s is not None:
            return self._end_time_s
        return 0.0 if self.t0 is None else max(0.0, self.plant.now() - self.t0)

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def event(self, kind: str, message: str, **data: Any) -> None:
        """Publish an event and write it into the episode."""
        self.bus.publish(kind, episode_id=self.episode_id, message=message, time_s=self.time_s, **data)
        if self.writer is not None:
            try:
                self.writer.add_event(self.time_s, kind, message, **data)
            except VitacError as exc:  # never let recording break the stop path
                log.warning("episode %s: event not recorded: %s", self.episode_id, exc)

    def _state_vector(self, q: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        if self.policy.state_space == "joint":
            return joint_vector(q, gripper)
        return cartesian_vector(self.kin.ee_pose(q), gripper)

    def _request(self, t: int, now: float, frames: dict, state_vec: np.ndarray) -> InferenceRequest:
        imgs = {}
        for name in ("top", "tactile"):
            img = frames[name].image
            pre = self.preprocessing.get(name)
            imgs[name] = pre.apply(img) if pre is not None else img
        frame_time = max(frames["top"].timestamp, frames["tactile"].timestamp)
        # wall-clock instant of the frame, for the end-to-end latency on the wall clock
        self._frame_wall[t] = time.perf_counter() - max(0.0, now - frame_time)
        if len(self._frame_wall) > 64:
            self._frame_wall.pop(next(iter(self._frame_wall)))
        return InferenceRequest(step=t, time=now, frame_time=frame_time, state=state_vec.astype(np.float32),
                                top=imgs["top"], tactile=imgs["tactile"])

    def _check_result(self, result: InferenceResult) -> None:
        if result.error is not None:
            raise ControllerFault(Fault(FaultKind.POLICY_ERROR, f"policy raised {type(result.error).__name__}: "
                                        f"{str(result.error)[:300]}", self.time_s))
        problem = _finite_output(result)
        if problem is not None:
            raise ControllerFault(Fault(FaultKind.NON_FINITE_OUTPUT, problem, self.time_s))
        self.inference_samples.append(result.compute_s)
        self.telemetry["inference_ms"] = result.compute_s * 1e3

    def _stall(self, seconds: float) -> None:
        """Lockstep sync mode: the world goes on for ``seconds`` [s] while the robot holds (no commands)."""
        hold = self.streamer.position
        self.plant.robot.command_joints(hold, np.zeros_like(hold))
        for _ in range(int(math.ceil(seconds / self.period - 1e-9))):
            self.plant.advance()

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
        if self.executor is not None and not self.sync:
            self.executor.drain()
        self.runner.reset()
        self.completion_rule.reset()
        self.deadlines.reset()
        self.policy.reset()
        self.event("state", "running", state=ControllerState.RUNNING.value)

    def _observe(self, now: float):
        state = self.plant.robot.read_state()
        self.safety.check_robot(state, self.time_s)
        frames = self.plant.read_frames()
        self.safety.check_frames(frames, now, self.time_s)
        self._last_frames = frames
        self._last_obs = (state, frames)
        return state, frames

    def prime(self, now: float) -> bool:
        """The first inference with the arm at rest; True once the run clock has started."""
        if not self._prime_submitted:
            state, frames = self._observe(now)
            req = self._request(0, now, frames, self._state_vector(state.joint_positions, state.gripper))
            self._prime_submitted = True
            if self.sync or self.executor is None:
                result = self.runner.infer_inline(req)
                if self.lockstep:
                    self._stall(result.compute_s if self.config.sim_inference_latency_s is None
                                else self.config.sim_inference_latency_s)
                self._disarm_next_tick = True
                return self._take_prime(result)
            self.executor.submit(req)
            return False
        result = self.executor.poll(now if not self.lockstep else self.plant.now())
        if result is None:
            return False
        return self._take_prime(result)

    def _take_prime(self, result: InferenceResult) -> bool:
        self._check_result(result)
        chunk = self.runner.prime(result)
        self.t0 = self.plant.now()
        self.next_step_time = self.t0
        self.phase = "running"
        self.event("chunk", f"first chunk after {result.compute_s * 1e3:.0f} ms", serial=chunk.serial, step=0,
                   latency_ms=result.latency_s * 1e3, skipped=0)
        return True

    # ------------------------------------------------------------------ policy step
    def policy_due(self, now: float) -> bool:
        if self.phase == "priming":
            return True
        return self.phase == "running" and now >= self.next_step_time - 1e-9

    def policy_step(self, now: float) -> None:
        """One policy step at clock ``now`` [s]; a :class:`ControllerFault` trips a controlled stop."""
        try:
            if self.phase == "priming":
                if not self.prime(now):
                    return
                now = self.plant.now()
            if self.phase != "running":
                return
            self._policy_step(now)
        except ControllerFault as exc:
            self.trip(exc.fault)
            self._record_fault_frame()
        except VitacError as exc:
            self.trip(Fault(FaultKind.INTERNAL, f"{type(exc).__name__}: {exc}", self.time_s))
            self._record_fault_frame()

    def _policy_step(self, now: float) -> None:
        if self.sync:
            t = self.steps_taken
        else:
            t = max(self.step, int(math.floor((now - self.t0) / self.dt + 1e-9)))
        self.step = t
        time_s = now - self.t0
        if time_s >= self.max_duration_s:
            self.request_stop("max_duration", ControllerState.STOPPED,
                              f"maximum duration {self.max_duration_s:g} s reached")
            return
        state, frames = self._observe(now)
        contact = self.extractor.extract(frames["tactile"].image) if self.extractor is not None else None
        self._update_contact(contact, frames)
        self.safety.check_contact(contact is not None, time_s)
        state_vec = self._state_vector(state.joint_positions, state.gripper)
        truth = self.plant.truth() if self.plant.sim else None
        if truth is not None:
            self._track_truth(truth)

        # inference: collect, request
        if self.sync:
            if self.runner.needs_chunk(t):
                result = self.runner.infer_inline(self._request(t, now, frames, state_vec))
                self._check_result(result)
                if self.lockstep:
                    self._stall(result.compute_s if self.config.sim_inference_latency_s is None
                                else self.config.sim_inference_latency_s)
                self.streamer.reset(self.streamer.position)  # the arm was held during the stall
                self.mapper.hold_current(self.streamer.position)
                self._disarm_next_tick = True
                self.runner.add_result(result)
        else:
            for result in self.runner.poll(self.plant.now() if self.lockstep else now):
                self._check_result(result)
                self.runner.add_result(result)

        sa = self.runner.action(t)  # hands over to a new chunk first, so the request below plans from it
        if not self.sync and self.runner.wants_request(t):
            self.runner.submit(self._request(t, now, frames, state_vec))
        target: JointTarget | None = None
        if sa is None:
            horizon = self.policy.chunk_size / self.fps
            if self.config.deadline_fault and self.runner.latency_estimate_s >= horizon:
                raise ControllerFault(Fault(
                    FaultKind.MISSED_DEADLINE, f"inference takes {self.runner.latency_estimate_s:.2f} s, longer than "
                    f"the chunk's horizon of {horizon:.2f} s ({self.policy.chunk_size} actions at {self.fps:g} Hz): "
                    f"every chunk arrives stale", time_s, {"latency_s": self.runner.latency_estimate_s,
                                                           "horizon_s": horizon}))
            with self.lock:
                self.streamer.stop()
                held = self.streamer.position
            self.mapper.hold_current(held)
            if self.runner.starved_steps == 1 or self.runner.starved_steps % 30 == 0:
                self.event("warning", f"no action for step {t}: the next chunk is late (inference "
                           f"{self.runner.latency_estimate_s * 1e3:.0f} ms); holding", warning="starved", step=t)
        else:
            if sa.new_chunk and sa.step > 0:
                self._e2e_frame_time = sa.chunk.frame_time
                self._e2e_wall_start = self._frame_wall.get(sa.chunk.step)
                self._e2e_after_serial = self.streamer.serial if self.remote else -1
                self.event("chunk", f"chunk {sa.chunk.serial} from step {sa.chunk.step}, entered at index {sa.index}",
                           serial=sa.chunk.serial, step=sa.chunk.step, latency_ms=sa.chunk.latency_s * 1e3,
                           skipped=sa.skipped)
            self.telemetry["completion"] = sa.completion
            if self.completion_rule.update(sa.completion):
                self.event("completion", f"predicted completion {sa.completion:.3f} >= {self.threshold:g} for "
                           f"{self.completion_rule.steps} steps", value=sa.completion, step=t)
                self._record(t, time_s, frames, state, state_vec, sa, None, truth)
                self.request_stop("completion", ControllerState.COMPLETED, "trace complete")
                return
            target = self.mapper.map(sa.action, sa.next_action)
            verdict = self.safety.check_manipulability(target.q, time_s)
            if verdict is not None:
                self.telemetry["manipulability"] = {a: float(w) for a, w in verdict.w.items()}
                for arm in verdict.new_warning:
                    self.event("warning", f"{arm} arm near a singularity: manipulability {verdict.w[arm]:.3g} is "
                               f"{verdict.ratio[arm]:.2f} of its maximum (alert below "
                               f"{self.config.manipulability_lambda_w:g})", warning="manipulability", arm=arm,
                               ratio=verdict.ratio[arm])
                if verdict.fault is not None:
                    raise ControllerFault(verdict.fault)
            self.telemetry["tcp_speed_mps"] = min(target.tcp_speed, self.config.max_tcp_speed)
            if self.config.gripper_mode == "policy":
                self.plant.robot.command_grippers(target.gripper)
            with self.lock:
                if self.phase == "running":
                    self.streamer.set_target(target.q, target.velocity, arrival_s=self.dt)
        self._record(t, time_s, frames, state, state_vec, sa, target, truth)
        self.steps_taken += 1
        self._policy_times.append(now)
        if len(self._policy_times) > 31:
            self._policy_times.pop(0)
            span = self._policy_times[-1] - self._policy_times[0]
            self.telemetry["policy_hz"] = (len(self._policy_times) - 1) / span if span > 0 else None
        if self.sync:
            self.next_step_time = max(self.next_step_time + self.dt, self.plant.now())
        else:
            self.next_step_time = self.t0 + (t + 1) * self.dt

    def _update_contact(self, contact, frames) -> None:
        from vitac.runtime.contact import draw_contact

        tactile = frames["tactile"].image
        if contact is None:
            self.telemetry["contact"] = {"present": False, "u": None, "v": None, "offset_px": None}
        else:
            cu, cv = (tactile.shape[1] - 1) / 2.0, (tactile.shape[0] - 1) / 2.0
            self.telemetry["contact"] = {"present": True, "u": float(contact.u), "v": float(contact.v),
                                         "offset_px": float(math.hypot(contact.u - cu, contact.v - cv))}
        self.views = {"top": frames["top"].image, "tactile": draw_contact(tactile, contact)}

    def _track_truth(self, truth) -> None:
        self._max_arc = max(self._max_arc, float(truth.arc_length_m))
        if not truth.holding and self._lost_at is None:
            self._lost_at = float(truth.arc_length_m)

    def _record_fault_frame(self) -> None:
        """A step that faulted after observing still leaves its observation in the episode."""
        if self.writer is None or self._last_obs is None or self._last_obs is self._recorded_obs:
            return
        state, frames = self._last_obs
        if any(frames.get(c) is None for c in ("top", "tactile")):
            return
        state_vec = self._state_vector(state.joint_positions, state.gripper)
        truth = self.plant.truth() if self.plant.sim else None
        t = self.step + (1 if len(self.writer) else 0)
        try:
            self._record(t, self.time_s, frames, state, state_vec, None, None, truth)
        except (ControllerFault, VitacError) as exc:
            log.warning("episode %s: the faulted step was not recorded: %s", self.episode_id, exc)

    def _record(self, t, time_s, frames, state, state_vec, sa, target: JointTarget | None, truth) -> None:
        if self.writer is None:
            return
        self._recorded_obs = self._last_obs
        q = np.asarray(state.joint_positions, float)
        grip = np.asarray(state.gripper, float)
        grip = np.where(np.isfinite(grip), grip, 0.0)
        action = np.asarray(sa.action if sa is not None else state_vec, float).copy()
        if self.policy.state_space == "cartesian":  # recorded as executed: quaternions renormalised
            for off in (3, 10):
                quat = action[off:off + 4]
                if np.all(np.isfinite(quat)) and np.linalg.norm(quat) > 1e-6:
                    action[off:off + 4] = canonical_quaternion(quat)
                else:
                    action[off:off + 4] = state_vec[off:off + 4]
        preds = {"step": float(t), "completion": np.nan if sa is None else sa.completion,
                 "chunk_serial": np.nan if sa is None else sa.chunk.serial,
                 "chunk_index": np.nan if sa is None else sa.index,
                 "skipped": 0.0 if sa is None else sa.skipped,
                 "inference_latency_ms": np.nan if sa is None else sa.chunk.latency_s * 1e3,
                 "tcp_speed_requested_mps": np.nan if target is None else target.tcp_speed,
                 "speed_clamped": np.nan if target is None else float(target.clamped),
                 "ik_position_error_m": np.nan if target is None else target.ik_position_error,
                 "ik_rotation_error_rad": np.nan if target is None else target.ik_rotation_error,
                 "servo_max_gap_ms": self.deadlines.max_gap * 1e3,
                 "contact_uv_px": np.array([self.telemetry["contact"]["u"] or np.nan,
                                            self.telemetry["contact"]["v"] or np.nan], float),
                 "manipulability": np.array([self.telemetry["manipulability"]["left"] or np.nan,
                                             self.telemetry["manipulability"]["right"] or np.nan], float)}
        kwargs: dict[str, Any] = {}
        if target is not None:
            kwargs["action_cartesian"] = np.concatenate([target.ee_pose, target.gripper])
            kwargs["action_joint"] = np.concatenate([target.q, target.gripper])
        ts = float(time_s) if self._last_ts is None else max(float(time_s), self._last_ts + 1e-6)
        try:
            self.writer.append(top=frames["top"].image, tactile=frames["tactile"].image, ee_pose=self.kin.ee_pose(q),
                               joint_positions=q, gripper=grip, qpos=state_vec,
                               action=np.where(np.isfinite(action), action, state_vec),
                               timestamp=ts,
                               sim=None if truth is None else truth.to_dict(), predictions=preds, **kwargs)
        except VitacError as exc:
            raise ControllerFault(Fault(FaultKind.INTERNAL, f"recording failed: {exc}", time_s)) from None
        self._last_ts = ts

    # ------------------------------------------------------------------ servo tick
    def servo_tick(self, tick_time: float) -> None:
        """One servo period: stream, command, advance; ``tick_time`` is the deadline clock [s]."""
        try:
            sample = self.streamer.update()
        except VitacError as exc:
            self._link_lost(exc)
            return
        self._command(sample.position, sample.velocity, tick_time, self.streamer.at_rest)

    def servo_rows(self, rows) -> None:
        """Servo-process mode: command and bookkeep every row the child produced (oldest first).

        The rows' timestamps are the child's command times, so the deadline bookkeeping and
        the bench measure the child's stream, not this thread's.
        """
        for row in rows:
            if self.phase == "done":
                return
            if not row.link_ok:
                self._link_lost(ControllerError("the servo process lost the robot link"))
                return
            self._command(row.position, row.velocity, row.time,
                          row.at_rest and row.serial == self.streamer.serial, row.serial)

    def _link_lost(self, exc: Exception) -> None:
        # No command reaches the robot: its own controller stops it (EGM's communication
        # timeout); the run ends here with the fault recorded.
        self.trip(Fault(FaultKind.LINK_LOST, f"cannot command the robot: {exc}", self.time_s))
        self.phase = "done"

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
                self.telemetry["servo_hz"] = 125.0 / (tick_time - self._rate_mark)
            self._rate_mark = tick_time
        armed = self.phase == "running" and not self._disarm_next_tick
        self._disarm_next_tick = False
        try:
            self.deadlines.tick(tick_time, self.time_s, armed=armed)
        except ControllerFault as exc:
            self.trip(exc.fault)
        if self._e2e_frame_time is not None and (serial is None or serial > self._e2e_after_serial):
            e2e = self.plant.now() - self._e2e_frame_time
            self.e2e_samples.append(e2e)
            self.telemetry["e2e_ms"] = e2e * 1e3
            self._e2e_frame_time = None
            if self._e2e_wall_start is not None:
                self.e2e_wall_samples.append((tick_time if serial is not None else time.perf_counter())
                                             - self._e2e_wall_start)
                self._e2e_wall_start = None
        if self.phase == "stopping" and at_rest:
            self._settle_ticks += 1
            measured = np.abs(np.asarray(self.plant.robot.read_state().joint_velocities, float)).max()
            if measured < REST_VELOCITY or self._settle_ticks * self.period >= SETTLE_TIMEOUT_S:
                self.phase = "done"

    # ------------------------------------------------------------------ stopping
    def trip(self, fault: Fault) -> None:
        """A fault: controlled stop, the fault recorded (first one wins)."""
        with self.lock:
            if self.phase in ("stopping", "done") or self.fault is not None:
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
            if self.phase in ("stopping", "done"):
                return
            self.stop_reason, self.final_state = reason, final_state
            self.phase = "stopping"
            self.stopped_at = self.plant.now()
            self.streamer.stop()
        self.event("state", f"stopping: {message or reason}", state=ControllerState.STOPPING.value, reason=reason)

    # ------------------------------------------------------------------ finish
    def timing(self) -> dict[str, Any]:
        periods = np.asarray(self.deadlines.periods, float)
        out: dict[str, Any] = {"servo_ticks": int(periods.size + 1), "missed_deadlines": self.deadlines.missed,
                               "max_servo_gap_ms": self.deadlines.max_gap * 1e3,
                               "starved_steps": self.runner.starved_steps,
                               "late_handovers": self.runner.late_handovers,
                               "latency_estimate_ms": self.runner.latency_estimate_s * 1e3}
        if periods.size:
            out["servo_period_p50_ms"] = float(np.median(periods) * 1e3)
            out["servo_period_p99_ms"] = float(np.percentile(periods, 99) * 1e3)
        if self.remote:  # where the stream came from: pid, SCHED_FIFO, pinned, memory locked
            out["servo_process"] = {**self.streamer.info, "lost_rows": self.streamer.lost_rows}
        if self.inference_samples:
            out["inference_ms_median"] = float(np.median(self.inference_samples) * 1e3)
        if self.e2e_samples:
            out["e2e_ms_median"] = float(np.median(self.e2e_samples) * 1e3)
        return out

    def outcome(self) -> dict[str, Any] | None:
        """Outcome fields: from ground truth in sim (paper IV-D via :mod:`vitac.runtime.outcome`)."""
        base = {"stop_reason": self.stop_reason, "state": self.final_state.value,
                "fault": None if self.fault is None else self.fault.to_dict(),
                "duration_s": self.time_s, "steps": self.steps_taken,
                "predicted_completion": self.telemetry["completion"]}
        if not self.plant.sim:
            base.update({"outcome": None, "labelled": False, "source": "robot (label it afterwards)"})
            return base
        from vitac.runtime.outcome import Outcome, classify_outcome, completion_ratio

        truth = self.plant.truth()
        self._track_truth(truth)
        o = classify_outcome(max_arc_reached_m=self._max_arc, final_arc_m=float(truth.arc_length_m),
                             length_m=float(truth.length_m), holding_at_end=bool(truth.holding),
                             collision=truth.collision is not None, lost_at_arc_m=self._lost_at)
        ratio = completion_ratio(float(truth.arc_length_m), float(truth.length_m), self._lost_at)
        base.update({"outcome": o.value, "completion_ratio": float(ratio),
                     "success_time_s": self.time_s if o == Outcome.SUCCESS else None,
                     "labelled": True, "source": "sim ground truth", "sim_event": truth.event,
                     "object": self.plant.object_name, "seed": getattr(self.plant, "seed", None)})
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
        path = None
        if self.writer is not None:
            try:
                if outcome is not None:
                    self.writer.set_outcome({**outcome, "timing": timing})
                if len(self.writer) == 0:
                    self.writer.discard()
                else:
                    path = self.writer.close()
            except Exception as exc:
                log.error("episode %s: could not close the episode file: %s", self.episode_id, exc)
                try:
                    path = self.writer.abandon()
                except Exception:
                    path = None
        self.summary = RunSummary(self.episode_id, path, self.final_state, self.stop_reason, self.fault,
                                  self.steps_taken, self.time_s, outcome, timing)
        return self.summary
