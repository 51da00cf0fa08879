"""Where policy inference runs: a worker thread (real time) or a modelled-latency lockstep.

Both executors take one :class:`InferenceRequest` at a time and hand back an
:class:`InferenceResult` once it is *available* on the controller's clock:

- :class:`ThreadedExecutor` runs ``policy.predict`` on its own thread (onnxruntime releases
  the GIL while it runs), so the control thread never waits for the network;
- :class:`LockstepExecutor` runs it at once in the caller's thread but releases the result
  only when the simulated clock reaches ``request.time + latency``, the latency being a
  setting (deterministic tests and evaluation) or the measured wall time of the call.
"""
from __future__ import annotations

import abc
import dataclasses
import os
import threading
import time
from collections.abc import Callable

import numpy as np

from vitac.runtime.policy_base import Policy, PolicyOutput

__all__ = ["InferenceRequest", "InferenceResult", "InferenceExecutor", "ThreadedExecutor", "LockstepExecutor",
           "run_policy", "pin_thread"]


@dataclasses.dataclass(frozen=True)
class InferenceRequest:
    """One observation to infer on.

    Attributes:
        step: policy step the chunk starts at: the step its images were captured at (with
            capture-delay compensation), else the step the observation was read.
        time: controller clock time of the request [s].
        frame_time: capture time of the oldest image used [s] (chunk start, end-to-end latency).
        state: (16,) policy state, raw units.
        top: preprocessed RGB uint8 (H, W, 3).
        tactile: preprocessed RGB uint8 (H, W, 3).
        observed_step: policy step at which the observation was read (None = ``step``).
        purpose: ``chunk`` (the next chunk to execute) or ``probe`` (a fresher completion
            for the stop rule; it becomes the next chunk only if one is due when it lands).
    """

    step: int
    time: float
    frame_time: float
    state: np.ndarray
    top: np.ndarray
    tactile: np.ndarray
    observed_step: int | None = None
    purpose: str = "chunk"


@dataclasses.dataclass(frozen=True)
class InferenceResult:
    """A finished inference.

    Attributes:
        request: what was asked.
        output: the chunk, or None when the policy raised.
        error: the exception the policy raised, or None.
        compute_s: wall time of ``predict`` [s].
        available_time: controller clock time at which the result became usable [s].
    """

    request: InferenceRequest
    output: PolicyOutput | None
    error: BaseException | None
    compute_s: float
    available_time: float

    @property
    def latency_s(self) -> float:
        """Request to availability on the controller clock [s]."""
        return self.available_time - self.request.time


def pin_thread(cpus: list[int] | None) -> bool:
    """Pin the calling thread to ``cpus`` (Linux ``sched_setaffinity``); False where unsupported or refused."""
    if not cpus or not hasattr(os, "sched_setaffinity"):
        return False
    try:
        os.sched_setaffinity(threading.get_native_id(), set(int(c) for c in cpus))
        return True
    except (OSError, ValueError):
        return False


def run_policy(policy: Policy, request: InferenceRequest) -> tuple[PolicyOutput | None, BaseException | None, float]:
    """``policy.predict`` on a request: (output, error, wall time [s]); never raises."""
    t0 = time.perf_counter()
    try:
        out = policy.predict(request.state, request.top, request.tactile)
        return out, None, time.perf_counter() - t0
    except Exception as exc:  # reported to the controller, which faults with the message
        return None, exc, time.perf_counter() - t0


class InferenceExecutor(abc.ABC):
    """Runs one request at a time."""

    @property
    @abc.abstractmethod
    def busy(self) -> bool:
        """True while a request is in flight (submitted, result not yet polled)."""

    @abc.abstractmethod
    def submit(self, request: InferenceRequest) -> None:
        """Start inferring; refused (RuntimeError) while busy."""

    @abc.abstractmethod
    def poll(self, now: float) -> InferenceResult | None:
        """The finished result if it is available at clock time ``now`` [s]."""

    def drain(self, timeout: float = 30.0) -> None:
        """Wait for and discard a request still in flight (from a run that ended mid-inference)."""
        if self.busy and hasattr(self, "wait"):
            self.wait(timeout)
        self.poll(float("inf"))

    def close(self) -> None:
        """Release the worker; idempotent."""


class LockstepExecutor(InferenceExecutor):
    """Simulated-clock inference: computed at submit, released after the modelled latency.

    Args:
        policy: the policy.
        latency_s: modelled latency [s]; None = the measured wall time of each call.
    """

    def __init__(self, policy: Policy, latency_s: float | None = None):
        self.policy, self.latency_s = policy, latency_s
        self._pending: InferenceResult | None = None

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def submit(self, request: InferenceRequest) -> None:
        if self._pending is not None:
            raise RuntimeError("an inference is already in flight")
        out, err, wall = run_policy(self.policy, request)
        latency = wall if self.latency_s is None else self.latency_s
        self._pending = InferenceResult(request, out, err, wall, request.time + latency)

    def poll(self, now: float) -> InferenceResult | None:
        if self._pending is not None and now + 1e-9 >= self._pending.available_time:
            result, self._pending = self._pending, None
            return result
        return None


class ThreadedExecutor(InferenceExecutor):
    """Inference on a worker thread; results are stamped with ``clock()`` when they finish.

    Args:
        policy: the policy.
        clock: the controller clock (``time.monotonic`` in real time) [s].
        on_result: optional callback run on the worker thread with each result (to wake
            the control loop).
        cpus: CPUs to pin the worker thread to (Linux; None = any).
    """

    def __init__(self, policy: Policy, clock: Callable[[], float] = time.monotonic,
                 on_result: Callable[[InferenceResult], None] | None = None, cpus: list[int] | None = None):
        self.policy, self.clock, self.on_result, self.cpus = policy, clock, on_result, cpus
        self._cond = threading.Condition()
        self._request: InferenceRequest | None = None
        self._result: InferenceResult | None = None
        self._in_flight = False
        self._closed = False
        self._thread = threading.Thread(target=self._work, name="vitac-inference", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        with self._cond:
            return self._in_flight

    def submit(self, request: InferenceRequest) -> None:
        with self._cond:
            if self._in_flight:
                raise RuntimeError("an inference is already in flight")
            if self._closed:
                raise RuntimeError("executor is closed")
            self._request, self._in_flight = request, True
            self._cond.notify_all()

    def poll(self, now: float) -> InferenceResult | None:
        with self._cond:
            if self._result is not None:
                result, self._result, self._in_flight = self._result, None, False
                return result
            return None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until a result is ready (or ``timeout`` [s]); True if one is."""
        with self._cond:
            return self._cond.wait_for(lambda: self._result is not None or self._closed, timeout) and \
                self._result is not None

    def _work(self) -> None:
        pin_thread(self.cpus)
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._request is not None or self._closed)
                if self._closed:
                    return
                request, self._request = self._request, None
            out, err, wall = run_policy(self.policy, request)
            result = InferenceResult(request, out, err, wall, self.clock())
            with self._cond:
                self._result = result
                self._cond.notify_all()
            if self.on_result is not None:
                self.on_result(result)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=10.0)
