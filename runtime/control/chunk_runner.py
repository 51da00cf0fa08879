"""Action chunks to one action per policy step: latency compensation, n_action_steps, ensembling.

The policy (paper section IV-C, ACT) maps the observation of step ``s`` to a chunk of
``k`` actions ``â_{s:s+k}`` and completions ``Î_{s:s+k}``; action ``j`` of the chunk is meant
for step ``s + j``. The runner hands out, for each policy step ``t``, the action meant for
``t``:

- **async** (default): the next observation is submitted ``L`` steps before the current
  chunk's hand-over step ``s + n_action_steps`` (``L`` = measured inference latency in steps
  + ``latency_margin_steps``), so the new chunk is there when it is needed and execution
  never waits at a chunk boundary. At the hand-over the new chunk is entered at index
  ``t - s_new``: the actions whose time passed during inference are skipped (latency
  compensation). A late chunk lets the old one run on while it has actions; a runner
  with no action for ``t`` is *starved* and returns None (the streamer then brings the arm
  to rest).
- **sync**: the caller runs inference inline when :meth:`needs_chunk` says so, and counts
  steps by actions taken, not by time (a synchronous ACT client: the loop stalls for one
  whole inference at every boundary; kept for comparison).
- ``n_action_steps``: actions executed from a chunk before the next one takes over (and
  never past the chunk's last action); None = the whole chunk, the paper's setting.
- ``temporal_ensembling`` (ACT): a new chunk is requested whenever none is in flight; the
  action for ``t`` is the average of every chunk's prediction for ``t`` with weights
  ``exp(-m i)``, ``i = 0`` for the oldest (ACT's convention); the paper keeps it off.

The **stop completion** of step ``t`` (:attr:`StepAction.stop_completion`) is the newest
received chunk's ``Î_t``, not the executed chunk's: the executed chunk may be a whole
chunk old, so its ``Î_t`` extrapolates up to ``k`` steps. With ``probe_from`` set, once the
executed chunk predicts at least that completion, an idle executor runs a *probe* on the
newest observation (:meth:`wants_probe`) whenever the probe would land before the next
chunk request is due, so a probe never delays a chunk; a probe only refreshes the stop
completion. (Adopting a probe as the next chunk was tried and dropped: its observation is
older than the request it displaces, and napkin over-tracing rose from 5 to 11 of 20.)
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from vitac.runtime.control.inference import InferenceExecutor, InferenceRequest, InferenceResult, run_policy
from vitac.runtime.errors import ConfigError
from vitac.runtime.policy_base import Policy, PolicyOutput
from vitac.runtime.transforms import align_quaternion_signs, canonical_quaternion

__all__ = ["Chunk", "StepAction", "ChunkRunner"]


@dataclasses.dataclass(frozen=True)
class Chunk:
    """A received chunk.

    Attributes:
        step: policy step its actions start at (``s``; the capture step of its images).
        actions: (k, 16) raw units.
        completion: (k,) in [0, 1].
        frame_time: capture time of the observation's oldest image [s].
        latency_s: request-to-availability time [s].
        serial: running number of chunks received in this run.
        observed_step: policy step at which the observation was read (``>= step``).
    """

    step: int
    actions: np.ndarray
    completion: np.ndarray
    frame_time: float
    latency_s: float
    serial: int
    observed_step: int = -1

    @property
    def k(self) -> int:
        return int(self.actions.shape[0])

    def covers(self, t: int) -> bool:
        return self.step <= t < self.step + self.k


@dataclasses.dataclass(frozen=True)
class StepAction:
    """The action for one policy step.

    Attributes:
        step: the policy step ``t``.
        action: (16,) raw units (quaternions not yet renormalised).
        completion: predicted completion ``Î_t``.
        next_action: (16,) the prediction for ``t + 1`` (velocity feed-forward), or None.
        chunk: the chunk the action came from (the newest, when ensembling).
        index: index of ``t`` in that chunk.
        skipped: actions of the chunk skipped at this hand-over (0 when not a hand-over).
        new_chunk: True on the step a chunk takes over.
        stop_completion: ``Î_t`` of the newest received chunk (what the stop rule reads);
            equals ``completion`` when the executed chunk is the newest.
        stop_chunk_step: start step of the chunk that gave ``stop_completion``.
        raw_joint: (16,) the source's own joint-space action (a teleoperation leader's joints
            mapped to the follower, and grippers), recorded as ``/action_raw/joint``; None =
            the executed joint command is recorded there.
        extras: further per-step figures of the source, recorded under ``/predictions``
            (a teleoperation source's haptic commands); None = none.
    """

    step: int
    action: np.ndarray
    completion: float
    next_action: np.ndarray | None
    chunk: Chunk
    index: int
    skipped: int
    new_chunk: bool
    stop_completion: float = float("nan")
    stop_chunk_step: int = -1
    raw_joint: np.ndarray | None = None
    extras: dict | None = None


def _check_output(out: PolicyOutput) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(out.actions, dtype=float)
    c = np.asarray(out.completion, dtype=float).reshape(-1)
    return a, c


class ChunkRunner:
    """Schedules inference and selects the action of each policy step.

    Args:
        policy: the policy (only used by :meth:`infer_inline`).
        executor: where async inference runs (None for sync use).
        fps: policy rate in [Hz].
        n_action_steps: actions executed per chunk (None = the whole chunk).
        temporal_ensembling: ACT temporal ensembling.
        ensembling_coefficient: ``m`` in ``exp(-m i)``.
        latency_margin_steps: head start on top of the measured latency [steps].
        latency_prior_s: latency assumed before one is measured [s].
        fresh_stop: the stop completion comes from the newest chunk (else the executed one).
        probe_from: executed completion from which an idle executor probes (None = never).
    """

    def __init__(self, policy: Policy, executor: InferenceExecutor | None, fps: float,
                 n_action_steps: int | None = None, temporal_ensembling: bool = False,
                 ensembling_coefficient: float = 0.01, latency_margin_steps: int = 1,
                 latency_prior_s: float | None = None, fresh_stop: bool = True,
                 probe_from: float | None = None):
        if not fps > 0:
            raise ConfigError("policy_rate_hz", fps, "expected a positive rate [Hz]")
        if n_action_steps is not None and n_action_steps < 1:
            raise ConfigError("n_action_steps", n_action_steps, "expected >= 1 or None (whole chunk)")
        self.policy, self.executor, self.fps = policy, executor, float(fps)
        self.n_action_steps = n_action_steps
        self.temporal_ensembling = bool(temporal_ensembling)
        self.m = float(ensembling_coefficient)
        self.margin = int(latency_margin_steps)
        self._latency_prior = latency_prior_s
        self.fresh_stop = bool(fresh_stop)
        self.probe_from = None if (probe_from is None or executor is None) else float(probe_from)
        self.reset()

    def reset(self) -> None:
        """Forget every chunk and latency sample (start of a run)."""
        self._chunks: list[Chunk] = []       # ensembling buffer, or [current] without ensembling
        self._pending: Chunk | None = None   # received, waiting for its hand-over (no ensembling)
        self._latencies: collections.deque[float] = collections.deque(maxlen=8)
        self._serial = 0
        self._entry_step = 0                 # step at which the current chunk took over
        self._last_switch_serial = -1
        self._freshest: Chunk | None = None  # the newest received chunk (stop completion)
        self._last_completion = 0.0          # executed Î of the last step (probe trigger)
        self.starved_steps = 0
        self.late_handovers = 0
        self.probes = 0

    # -- latency ------------------------------------------------------------------------
    @property
    def latency_estimate_s(self) -> float:
        """The inference latency planned for [s]: the largest of the last 8 measured, else the prior."""
        if self._latencies:
            return max(self._latencies)
        return self._latency_prior if self._latency_prior is not None else 0.0

    @property
    def lead_steps(self) -> int:
        """Steps of head start a request needs: max(1, ceil(latency * fps)) + margin.

        A result is picked up at the start of a policy step, so even an instant inference
        submitted at step ``t`` is first usable at ``t + 1``.
        """
        return max(1, int(math.ceil(self.latency_estimate_s * self.fps - 1e-9))) + self.margin

    # -- chunks -------------------------------------------------------------------------
    @property
    def current(self) -> Chunk | None:
        return self._chunks[-1] if self._chunks else None

    def _handover_step(self, chunk: Chunk) -> int:
        """Step at which the next chunk takes over: ``n_action_steps`` after this one did,
        and never past this chunk's last action."""
        end = chunk.step + chunk.k
        if self.n_action_steps is None:
            return end
        return min(self._entry_step + self.n_action_steps, end)

    def add_result(self, result: InferenceResult) -> Chunk:
        """Take in a finished inference (its latency is measured); returns the chunk.

        A chunk request's result waits for its hand-over; a probe's only refreshes the stop
        completion. The caller checks ``result.error`` and finiteness before (the controller faults).
        """
        actions, completion = _check_output(result.output)
        self._latencies.append(max(0.0, result.latency_s))
        req = result.request
        observed = req.step if req.observed_step is None else req.observed_step
        chunk = Chunk(req.step, actions, completion, req.frame_time, result.latency_s, self._serial, observed)
        self._serial += 1
        if self._freshest is None or chunk.step >= self._freshest.step:
            self._freshest = chunk
        if self.temporal_ensembling or not self._chunks:
            self._chunks.append(chunk)
        elif req.purpose != "probe":
            self._pending = chunk
        return chunk

    def _chunk_due(self, t: int) -> bool:
        cur = self.current
        return cur is None or t >= self._handover_step(cur) - self.lead_steps

    def poll(self, now: float) -> list[InferenceResult]:
        """Finished inferences available at clock time ``now`` [s] (not yet added)."""
        if self.executor is None:
            return []
        result = self.executor.poll(now)
        return [] if result is None else [result]

    def wants_request(self, t: int) -> bool:
        """Async: whether the observation of step ``t`` should be submitted now."""
        if self.executor is None or self.executor.busy:
            return False
        if self.temporal_ensembling:
            return True
        if self._pending is not None:
            return False
        return self._chunk_due(t)

    def wants_probe(self, t: int) -> bool:
        """Async: whether to run a probe on the observation of step ``t`` (a fresher stop completion).

        Only once the executed completion reached ``probe_from``, with the executor idle, no
        chunk waiting for its hand-over, and the probe's result due (``lead_steps``) before
        the next chunk request is: a probe never holds up a chunk.
        """
        if self.probe_from is None or self.temporal_ensembling or self.executor is None or self.executor.busy:
            return False
        if self._pending is not None or self.current is None:
            return False
        if self._chunk_due(t + self.lead_steps):
            return False
        return self._last_completion >= self.probe_from

    def submit(self, request: InferenceRequest) -> None:
        """Async: hand the request to the executor."""
        if request.purpose == "probe":
            self.probes += 1
        self.executor.submit(request)

    def needs_chunk(self, t: int) -> bool:
        """Sync: whether step ``t`` must wait for a new inference."""
        cur = self.current
        if self.temporal_ensembling:
            return True
        return cur is None or t >= self._handover_step(cur) or not cur.covers(t)

    def infer_inline(self, request: InferenceRequest, now: float | None = None) -> InferenceResult:
        """Sync: run the policy in the caller's thread; the result's availability is ``now``
        (or request time + compute time)."""
        out, err, wall = run_policy(self.policy, request)
        avail = request.time + wall if now is None else now
        return InferenceResult(request, out, err, wall, avail)

    def prime(self, result: InferenceResult) -> Chunk:
        """Take in the first chunk of a run as if its observation were at step 0.

        The arm is at rest while the first inference runs, so its observation is still
        current when the chunk arrives; the run clock starts then.
        """
        req = dataclasses.replace(result.request, step=0, observed_step=0)
        return self.add_result(dataclasses.replace(result, request=req))

    # -- selection ----------------------------------------------------------------------
    def _switch(self, t: int) -> int | None:
        """Hand over to the pending chunk when due; returns the skipped count on a switch."""
        cur, pend = self.current, self._pending
        if pend is None:
            return None
        due = cur is None or t >= self._handover_step(cur) or not cur.covers(t)
        if not due:
            return None
        if cur is not None and t > self._handover_step(cur) and cur.covers(t - 1):
            self.late_handovers += 1
        self._chunks = [pend]
        self._pending = None
        self._entry_step = t
        return max(0, t - pend.step)

    def _ensemble(self, t: int) -> tuple[np.ndarray, float] | None:
        covering = [c for c in self._chunks if c.covers(t)]
        if not covering:
            return None
        w = np.exp(-self.m * np.arange(len(covering)))  # oldest first, ACT's convention
        w = w / w.sum()
        acts = np.stack([c.actions[t - c.step] for c in covering])
        comp = np.array([c.completion[t - c.step] for c in covering])
        a = (w[:, None] * acts).sum(axis=0)
        if acts.shape[1] == 16:  # keep averaged quaternions consistent in sign before summing
            for off in (3, 10):
                q = acts[:, off:off + 4]
                q = align_quaternion_signs(q, q[-1])
                qa = (w[:, None] * q).sum(axis=0)
                if np.linalg.norm(qa) > 1e-9 and np.all(np.isfinite(qa)):
                    a[off:off + 4] = canonical_quaternion(qa)
        return a, float((w * comp).sum())

    def _stop_completion(self, t: int, executed: float, executed_step: int) -> tuple[float, int]:
        """The newest chunk's ``Î_t`` and its start step (else the executed value)."""
        fresh = self._freshest
        if not self.fresh_stop or fresh is None or not fresh.covers(t) or fresh.step < executed_step:
            return executed, executed_step
        return float(fresh.completion[t - fresh.step]), fresh.step

    def action(self, t: int) -> StepAction | None:
        """The action for policy step ``t`` (None when starved)."""
        sa = self._select(t)
        if sa is not None:
            self._last_completion = sa.completion
        return sa

    def _select(self, t: int) -> StepAction | None:
        if self.temporal_ensembling:
            self._chunks = [c for c in self._chunks if c.step + c.k > t]
            got = self._ensemble(t)
            if got is None:
                self.starved_steps += 1
                return None
            nxt = self._ensemble(t + 1)
            newest = self._chunks[-1]
            new = newest.serial != self._last_switch_serial
            self._last_switch_serial = newest.serial
            stop, stop_step = self._stop_completion(t, got[1], newest.step)
            return StepAction(t, got[0], got[1], None if nxt is None else nxt[0], newest, t - newest.step,
                              max(0, t - newest.step) if new else 0, new, stop, stop_step)
        skipped = self._switch(t)
        cur = self.current
        if cur is None or not cur.covers(t):
            self.starved_steps += 1
            return None
        j = t - cur.step
        nxt = cur.actions[j + 1] if j + 1 < cur.k else None
        new = cur.serial != self._last_switch_serial
        self._last_switch_serial = cur.serial
        stop, stop_step = self._stop_completion(t, float(cur.completion[j]), cur.step)
        return StepAction(t, cur.actions[j], float(cur.completion[j]), nxt, cur, j,
                          skipped or 0, new, stop, stop_step)
