"""The learnt policy as an action source: observations -> inference requests -> chunks -> one action per step.

:class:`PolicySource` wraps a :class:`~vitac.runtime.policy_base.Policy` (the ONNX
policy, or the scripted expert behind the same interface) with the model's preprocessing,
an inference executor and the :class:`~vitac.runtime.control.chunk_runner.ChunkRunner`
(latency compensation, ``n_action_steps``, temporal ensembling; paper section IV-C, ACT):

- **async**: finished inferences are collected at every step, the next observation is
  submitted early enough that execution never waits at a chunk boundary;
- **sync** (the comparison): inference runs inline whenever a chunk is needed and the
  loop waits for it with the arm held (:attr:`SourceStep.blocked_s`).

A request's chunk starts at the step its images were *captured* (the oldest of the two
frames' capture timestamps, ``t - round(age * fps)``; ``capture_delay_compensation``), and
near the end of a trace an idle executor probes the newest observation so that the stop
rule reads a fresh completion (``stop_prediction``, ``fresh_stop_from``; async only, a
synchronous probe would hold the arm).

Every result is checked before its chunk is used: a policy exception is a
``policy_error`` fault, a wrong shape or a non-finite value a ``non_finite_output`` fault,
and inference slower than the chunk's horizon (every chunk would arrive stale) a
``missed_deadline`` fault when deadlines fault.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from vitac.runtime.control.action_source import ActionSource, SourceStep
from vitac.runtime.control.chunk_runner import ChunkRunner
from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.control.inference import InferenceExecutor, InferenceRequest, InferenceResult
from vitac.runtime.control.states import ControllerFault, Fault, FaultKind
from vitac.runtime.control.step_record import Observation, RunEvent
from vitac.runtime.policy_base import Policy
from vitac.runtime.preprocessing import ImagePreprocessing

__all__ = ["PolicySource", "output_problem"]


def output_problem(result: InferenceResult) -> str | None:
    """What is wrong with a policy output (shapes ``(k, 16)`` / ``(k,)``, all finite), None if nothing."""
    out = result.output
    a, c = np.asarray(out.actions, dtype=float), np.asarray(out.completion, dtype=float)
    if a.ndim != 2 or a.shape[1] != 16 or c.shape != (a.shape[0],):
        return f"policy output shapes actions {a.shape}, completion {c.shape}; expected (k, 16) and (k,)"
    if not np.all(np.isfinite(a)) or not np.all(np.isfinite(c)):
        return (f"policy output has non-finite values ({int((~np.isfinite(a)).sum())} in actions, "
                f"{int((~np.isfinite(c)).sum())} in completion)")
    return None


class PolicySource(ActionSource):
    """A policy's chunks as one action per policy step.

    Args:
        policy: the policy.
        config: controller settings (chunk execution, latency, deadlines, modelled latency).
        fps: the run's policy rate [Hz].
        executor: where async inference runs; None = sync (inline) inference.
        preprocessing: camera name -> the model's crop/resize (``apply(image)``); a camera
            without one is passed as captured. A camera whose model takes the start frame
            (``start_frame``) gets the run's first processed frame beside each new one.
    """

    def __init__(self, policy: Policy, config: ControllerConfig, fps: float, executor: InferenceExecutor | None,
                 preprocessing: Mapping[str, ImagePreprocessing] | None = None):
        self.policy, self.config, self.executor = policy, config, executor
        self.name = "policy"
        self.state_space = policy.state_space
        self.stop_rule = getattr(policy, "stop_rule", None)
        self.fps = float(fps)
        self.chunk_size = int(policy.chunk_size)
        self.sync = executor is None
        self.preprocessing = dict(preprocessing or {})
        fresh = config.stop_prediction == "freshest"
        self.runner = ChunkRunner(policy, executor, self.fps, config.n_action_steps, config.temporal_ensembling,
                                  config.ensembling_coefficient, config.latency_margin_steps,
                                  config.latency_prior_s, fresh_stop=fresh,
                                  probe_from=config.fresh_stop_from if fresh else None)
        self.compute_samples: list[float] = []
        self._prime_submitted = False
        #: camera -> the run's first processed frame (cameras whose model takes it; kept from ``begin``).
        self._start_frames: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ ActionSource
    def begin(self) -> None:
        if self.executor is not None:
            self.executor.drain()
        self.runner.reset()
        self.policy.reset()
        self.compute_samples = []
        self._prime_submitted = False
        self._start_frames = {}

    def prime(self, observation: Observation) -> SourceStep:
        """The first inference, submitted once; its chunk's action 0 starts the run."""
        if not self._prime_submitted:
            self._prime_submitted = True
            request = self._request(observation)
            if self.sync:
                result = self.runner.infer_inline(request)
                return self._take_prime(result, blocked_s=self._blocked_s(result))
            self.executor.submit(request)
            return SourceStep()
        result = self.executor.poll(observation.now)
        return SourceStep() if result is None else self._take_prime(result)

    def act(self, observation: Observation) -> SourceStep:
        t, compute, blocked, events = observation.step, [], None, []
        if self.sync:
            if self.runner.needs_chunk(t):
                result = self.runner.infer_inline(self._request(observation))
                compute.append(self._check(result, observation.time_s))
                blocked = self._blocked_s(result)
                self.runner.add_result(result)
        else:
            for result in self.runner.poll(observation.now):
                compute.append(self._check(result, observation.time_s))
                self.runner.add_result(result)
        sa = self.runner.action(t)  # hands over to a new chunk first, so a request below plans from it
        if not self.sync and self.runner.wants_request(t):
            self.runner.submit(self._request(observation))
        elif not self.sync and self.runner.wants_probe(t):
            self.runner.submit(self._request(observation, purpose="probe"))
        if sa is None:
            horizon = self.chunk_size / self.fps
            latency = self.runner.latency_estimate_s
            if self.config.deadline_fault and latency >= horizon:
                raise ControllerFault(Fault(
                    FaultKind.MISSED_DEADLINE, f"inference takes {latency:.2f} s, longer than the chunk's horizon "
                    f"of {horizon:.2f} s ({self.chunk_size} actions at {self.fps:g} Hz): every chunk arrives stale",
                    observation.time_s, {"latency_s": latency, "horizon_s": horizon}))
            starved = self.runner.starved_steps
            if starved == 1 or starved % 30 == 0:
                events.append(RunEvent("warning", f"no action for step {t}: the next chunk is late (inference "
                                       f"{latency * 1e3:.0f} ms); holding", observation.time_s,
                                       {"warning": "starved", "step": t}))
        elif sa.new_chunk and sa.step > 0:
            events.append(RunEvent("chunk", f"chunk {sa.chunk.serial} from step {sa.chunk.step}, entered at index "
                                   f"{sa.index}", observation.time_s,
                                   {"serial": sa.chunk.serial, "step": sa.chunk.step,
                                    "latency_ms": sa.chunk.latency_s * 1e3, "skipped": sa.skipped}))
        return SourceStep(sa, blocked, tuple(compute), tuple(events))

    def timing(self) -> dict[str, Any]:
        out: dict[str, Any] = {"starved_steps": self.runner.starved_steps,
                               "late_handovers": self.runner.late_handovers,
                               "stop_probes": self.runner.probes,
                               "latency_estimate_ms": self.runner.latency_estimate_s * 1e3}
        if self.compute_samples:
            out["inference_ms_median"] = float(np.median(self.compute_samples) * 1e3)
        return out

    # ------------------------------------------------------------------ helpers
    def _request(self, observation: Observation, purpose: str = "chunk") -> InferenceRequest:
        frames, images = observation.frames, {}
        for name in ("top", "tactile"):
            pre = self.preprocessing.get(name)
            image = frames[name].image
            if pre is None:
                images[name] = image
                continue
            image = pre.apply(image)
            if pre.start_frame:  # the run's first request sees its own frame beside itself
                image = pre.network_image(image, self._start_frames.setdefault(name, image))
            images[name] = image
        frame_time = min(frames["top"].timestamp, frames["tactile"].timestamp)
        return InferenceRequest(step=self._chunk_start(observation, frame_time), time=observation.now,
                                frame_time=frame_time, state=observation.state_vector.astype(np.float32),
                                top=images["top"], tactile=images["tactile"], observed_step=observation.step,
                                purpose=purpose)

    def _chunk_start(self, observation: Observation, frame_time: float) -> int:
        """The step the chunk starts at: the capture step of the oldest frame (compensated), else now's."""
        if not self.config.capture_delay_compensation:
            return observation.step
        age_steps = int(round(max(0.0, observation.now - frame_time) * self.fps))
        return max(0, observation.step - age_steps)

    def _blocked_s(self, result: InferenceResult) -> float:
        """How long the loop waits for an inline inference: the modelled latency, else the measured one [s]."""
        modelled = self.config.sim_inference_latency_s
        return result.compute_s if modelled is None else modelled

    def _check(self, result: InferenceResult, time_s: float) -> float:
        """Fault on a policy error or a bad output; the result's compute time [s]."""
        if result.error is not None:
            raise ControllerFault(Fault(FaultKind.POLICY_ERROR, f"policy raised {type(result.error).__name__}: "
                                        f"{str(result.error)[:300]}", time_s))
        problem = output_problem(result)
        if problem is not None:
            raise ControllerFault(Fault(FaultKind.NON_FINITE_OUTPUT, problem, time_s))
        self.compute_samples.append(result.compute_s)
        return result.compute_s

    def _take_prime(self, result: InferenceResult, blocked_s: float | None = None) -> SourceStep:
        compute = self._check(result, 0.0)
        chunk = self.runner.prime(result)
        event = RunEvent("chunk", f"first chunk after {result.compute_s * 1e3:.0f} ms", 0.0,
                         {"serial": chunk.serial, "step": 0, "latency_ms": result.latency_s * 1e3, "skipped": 0})
        return SourceStep(None, blocked_s, (compute,), (event,), ready=True)
