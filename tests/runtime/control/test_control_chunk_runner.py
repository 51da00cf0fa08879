"""Chunk runner: latency compensation, hand-over timing, n_action_steps, ensembling, executors."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from vitac.runtime.control.chunk_runner import ChunkRunner
from vitac.runtime.control.inference import InferenceRequest, LockstepExecutor, ThreadedExecutor
from vitac.runtime.policy_base import Policy, PolicyOutput

FPS = 30.0


class StepCodePolicy(Policy):
    """Action j of a chunk encodes the step it is meant for: ``state[0] + j`` (state[0] = obs step)."""

    def __init__(self, k: int = 60, sleep_s: float = 0.0):
        self.chunk_size, self.sleep_s, self.calls = k, sleep_s, 0

    def predict(self, state, top, tactile):
        self.calls += 1
        if self.sleep_s:
            time.sleep(self.sleep_s)
        a = np.zeros((self.chunk_size, 16))
        a[:, 0] = state[0] + np.arange(self.chunk_size)
        a[:, 3] = 1.0
        a[:, 10] = 1.0
        return PolicyOutput(a, np.linspace(0.0, 1.0, self.chunk_size))


def _request(t: int, now: float) -> InferenceRequest:
    state = np.zeros(16)
    state[0] = t
    img = np.zeros((4, 4, 3), np.uint8)
    return InferenceRequest(step=t, time=now, frame_time=now, state=state, top=img, tactile=img)


def _run(runner: ChunkRunner, steps: int, prime_latency_s: float = 0.0):
    """Drive the runner on a simulated clock (first chunk primed); returns the StepActions."""
    first = runner.infer_inline(_request(0, 0.0), now=prime_latency_s)
    runner.prime(first)
    out = []
    for t in range(steps):
        now = t / FPS
        for r in runner.poll(now):
            runner.add_result(r)
        out.append(runner.action(t))
        if runner.wants_request(t):  # after the hand-over, as the controller does
            runner.submit(_request(t, now))
    return out


@pytest.mark.parametrize("latency_s", [0.0, 0.2, 0.8])
def test_async_never_starves_and_hands_out_the_action_meant_for_each_step(latency_s):
    """With a chunk requested ``latency`` early, every step gets the action meant for it (no wait, no stale action)."""
    policy = StepCodePolicy()
    runner = ChunkRunner(policy, LockstepExecutor(policy, latency_s), FPS, latency_prior_s=latency_s)
    actions = _run(runner, 400, latency_s)
    assert all(a is not None for a in actions)
    assert [a.action[0] for a in actions] == list(range(400))
    assert runner.starved_steps == 0 and runner.late_handovers == 0


def test_async_skips_the_actions_whose_time_passed_during_inference():
    """At a hand-over the new chunk is entered at index ``t - s_obs`` (>= latency in steps)."""
    policy = StepCodePolicy()
    runner = ChunkRunner(policy, LockstepExecutor(policy, 0.5), FPS, latency_prior_s=0.5)
    actions = _run(runner, 300, 0.5)
    handovers = [a for a in actions if a.new_chunk and a.step > 0]
    assert len(handovers) >= 3
    for a in handovers:
        assert a.skipped == a.index == a.step - a.chunk.step
        assert a.skipped >= int(np.ceil(0.5 * FPS))
        assert a.index + runner.lead_steps - runner.margin <= a.chunk.k


def test_underestimated_latency_runs_the_old_chunk_on_and_then_learns():
    """A latency prior that is too small starves the first hand-over, then never again once latency is measured."""
    policy = StepCodePolicy()
    runner = ChunkRunner(policy, LockstepExecutor(policy, 0.6), FPS, latency_prior_s=0.0, latency_margin_steps=0)
    actions = _run(runner, 600)
    assert [a.action[0] for a in actions if a is not None] == [a.step for a in actions if a is not None]
    assert runner.starved_steps >= 1 and actions[59] is not None and actions[60] is None
    assert abs(runner.latency_estimate_s - 0.6) < 1e-9
    late_after = [a for a in actions[300:] if a is None]
    assert not late_after


def test_n_action_steps_sets_the_handover_index():
    """With n_action_steps = 20 and no latency, a new chunk takes over every 20 steps (observed one step before)."""
    policy = StepCodePolicy()
    runner = ChunkRunner(policy, LockstepExecutor(policy, 0.0), FPS, n_action_steps=20, latency_margin_steps=0)
    actions = _run(runner, 100)
    switches = [a.step for a in actions if a.new_chunk]
    assert switches == [0, 20, 40, 60, 80]
    assert all(a.index <= 20 for a in actions)
    assert all(a.skipped == 1 for a in actions if a.new_chunk and a.step > 0)


def test_sync_mode_needs_a_chunk_exactly_at_each_boundary():
    """Sync: an inline inference is needed at step 0 and every n_action_steps, executed from index 0."""
    policy = StepCodePolicy()
    runner = ChunkRunner(policy, None, FPS, n_action_steps=25)
    needed = []
    for t in range(100):
        if runner.needs_chunk(t):
            needed.append(t)
            runner.add_result(runner.infer_inline(_request(t, 0.0)))
        a = runner.action(t)
        assert a is not None and a.action[0] == t and a.skipped == 0
    assert needed == [0, 25, 50, 75]


def test_temporal_ensembling_averages_overlapping_predictions_with_act_weights():
    """Ensembled action = sum_i exp(-m i) a_i / sum exp(-m i) over the chunks covering the step, oldest first."""
    rng = np.random.default_rng(0)

    class RandomPolicy(StepCodePolicy):
        def predict(self, state, top, tactile):
            a = rng.normal(size=(self.chunk_size, 16))
            a[:, 3:7] = [1, 0, 0, 0]
            a[:, 10:14] = [1, 0, 0, 0]
            return PolicyOutput(a, rng.uniform(size=self.chunk_size))

    policy = RandomPolicy(k=10)
    runner = ChunkRunner(policy, LockstepExecutor(policy, 0.0), FPS, temporal_ensembling=True,
                         ensembling_coefficient=0.3)
    chunks = []
    first = runner.infer_inline(_request(0, 0.0), now=0.0)
    chunks.append(runner.prime(first))
    got = None
    for t in range(6):
        for r in runner.poll(t / FPS):
            chunks.append(runner.add_result(r))
        if runner.wants_request(t):
            runner.submit(_request(t, t / FPS))
        got = runner.action(t)
    covering = [c for c in chunks if c.covers(5)]
    assert len(covering) >= 3
    w = np.exp(-0.3 * np.arange(len(covering)))
    expect = sum(wi * c.actions[5 - c.step] for wi, c in zip(w, covering)) / w.sum()
    np.testing.assert_allclose(got.action[:3], expect[:3], atol=1e-12)
    np.testing.assert_allclose(got.completion, sum(wi * c.completion[5 - c.step] for wi, c in zip(w, covering)) / w.sum())


def test_threaded_executor_runs_inference_off_the_calling_thread():
    """The threaded executor returns the result of a slow policy without blocking submit, on another thread."""
    seen = []

    class ThreadPolicy(StepCodePolicy):
        def predict(self, state, top, tactile):
            seen.append(threading.current_thread().name)
            return super().predict(state, top, tactile)

    policy = ThreadPolicy(sleep_s=0.05)
    ex = ThreadedExecutor(policy)
    try:
        ex.submit(_request(7, time.monotonic()))
        assert ex.busy
        with pytest.raises(RuntimeError):
            ex.submit(_request(8, time.monotonic()))
        assert ex.wait(timeout=5.0)
        result = ex.poll(time.monotonic())
        assert result is not None and result.error is None and not ex.busy
        assert result.output.actions[0, 0] == 7
        assert result.latency_s == result.available_time - result.request.time  # on the executor's clock
        assert seen == ["vitac-inference"]
    finally:
        ex.close()


def test_policy_exception_comes_back_as_a_result_error():
    """An exception inside predict is returned in the result (the controller faults on it), not raised."""

    class Broken(StepCodePolicy):
        def predict(self, state, top, tactile):
            raise ValueError("bad input tensor")

    policy = Broken()
    ex = LockstepExecutor(policy, 0.1)
    ex.submit(_request(0, 0.0))
    assert ex.poll(0.05) is None
    r = ex.poll(0.1)
    assert isinstance(r.error, ValueError) and r.output is None
