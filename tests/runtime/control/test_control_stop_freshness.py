"""The stop rule reads the freshest completion; chunks start at their pictures' capture step (issue 14)."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.control.chunk_runner import ChunkRunner
from vitac.runtime.control.completion_stop import CompletionStop
from vitac.runtime.control.inference import InferenceRequest, LockstepExecutor
from vitac.runtime.policy_base import Policy, PolicyOutput
from vitac.runtime.sim.cameras import SimCamera

FPS = 30.0
END_STEP = 100  # the observation of this step (and later) shows the trace finished


class EndSeeingPolicy(Policy):
    """Action j encodes the step it is meant for (``state[0] + j``); the completion of every index is
    1 when the observation's step is at or past END_STEP, else 0 (a head that sees the end but does not
    extrapolate)."""

    def __init__(self, k: int = 30, end_step: int = END_STEP):
        self.chunk_size, self.calls, self.end_step = k, 0, end_step

    def predict(self, state, top, tactile):
        self.calls += 1
        a = np.zeros((self.chunk_size, 16))
        a[:, 0] = state[0] + np.arange(self.chunk_size)
        a[:, 3] = a[:, 10] = 1.0
        return PolicyOutput(a, np.full(self.chunk_size, 1.0 if state[1] >= self.end_step else 0.0))


def _request(t: int, now: float, start: int, purpose: str = "chunk") -> InferenceRequest:
    state = np.zeros(16)
    state[0], state[1] = start, start  # the picture is of step `start`
    img = np.zeros((4, 4, 3), np.uint8)
    return InferenceRequest(step=start, time=now, frame_time=start / FPS, state=state, top=img, tactile=img,
                            observed_step=t, purpose=purpose)


def _stop_step(runner: ChunkRunner, delay_steps: int = 0, steps: int = 400) -> tuple[int, list]:
    """Drive the runner as PolicySource does; the step the completion rule stops at, and the actions."""
    rule = CompletionStop(0.985, 3)
    runner.prime(runner.infer_inline(_request(0, 0.0, 0), now=0.0))
    actions = []
    for t in range(steps):
        now = t / FPS
        for r in runner.poll(now):
            runner.add_result(r)
        sa = runner.action(t)
        actions.append(sa)
        start = max(0, t - delay_steps)
        if runner.wants_request(t):
            runner.submit(_request(t, now, start))
        elif runner.wants_probe(t):
            runner.submit(_request(t, now, start, "probe"))
        if sa is not None and rule.update(sa.stop_completion):
            return t, actions
    raise AssertionError("never stopped")


@pytest.mark.parametrize("latency_s", [0.03, 0.1])
def test_the_stop_uses_the_newest_prediction_not_the_executed_chunks(latency_s):
    """With whole-chunk execution (k = 30) the executed chunk is up to 1 s old: reading its completion
    stops up to a chunk after the end was seen; probing the newest observation stops within
    latency + 3 steps, plus the probe-free window before a chunk request (a probe never delays a
    chunk), wherever the end falls in the chunk schedule."""
    lead = int(np.ceil(latency_s * FPS)) + 1
    late_fresh, late_stale = [], []
    for end in range(90, 121):
        policy = EndSeeingPolicy(end_step=end)
        fresh = ChunkRunner(policy, LockstepExecutor(policy, latency_s), FPS, latency_prior_s=latency_s,
                            fresh_stop=True, probe_from=0.0)
        stop, actions = _stop_step(fresh)
        late_fresh.append(stop - end)
        assert fresh.probes > 0
        # probing never costs an action: every step still gets the action meant for it
        assert all(a is not None for a in actions) and [a.action[0] for a in actions] == list(range(len(actions)))
        assert fresh.starved_steps == 0 and fresh.late_handovers == 0

        policy = EndSeeingPolicy(end_step=end)
        stale = ChunkRunner(policy, LockstepExecutor(policy, latency_s), FPS, latency_prior_s=latency_s,
                            fresh_stop=False)
        late_stale.append(_stop_step(stale)[0] - end)
        assert stale.probes == 0
    assert 2 <= min(late_fresh) and max(late_fresh) <= 2 * lead + 3
    assert max(late_stale) >= 30 - lead  # about a whole chunk late


def test_probes_start_only_once_the_executed_completion_reaches_the_arm_level():
    """Below ``probe_from`` the executor is left alone (one inference per chunk)."""
    policy = EndSeeingPolicy()
    runner = ChunkRunner(policy, LockstepExecutor(policy, 0.03), FPS, latency_prior_s=0.03,
                         fresh_stop=True, probe_from=0.5)
    runner.prime(runner.infer_inline(_request(0, 0.0, 0), now=0.0))
    requests = 0
    for t in range(90):  # completion stays 0 before END_STEP
        for r in runner.poll(t / FPS):
            runner.add_result(r)
        runner.action(t)
        assert not runner.wants_probe(t)
        if runner.wants_request(t):
            runner.submit(_request(t, t / FPS, t))
            requests += 1
    assert runner.probes == 0 and policy.calls == 1 + requests <= 1 + 90 // 25


def test_a_chunk_starts_at_its_capture_step_so_delayed_pictures_skip_the_passed_actions():
    """A picture 3 steps old gives a chunk that starts 3 steps back: the action for step t is still the one
    meant for t (the chunk is entered 3 indices further on)."""
    policy = EndSeeingPolicy()
    runner = ChunkRunner(policy, LockstepExecutor(policy, 0.05), FPS, latency_prior_s=0.05, fresh_stop=True,
                         probe_from=0.0)
    stop, actions = _stop_step(runner, delay_steps=3)
    assert [a.action[0] for a in actions] == list(range(len(actions)))
    handovers = [a for a in actions if a.new_chunk and a.step > 0]
    assert handovers and all(a.chunk.observed_step - a.chunk.step == 3 for a in handovers)
    assert all(a.skipped >= 3 + 2 for a in handovers)
    # the picture of END_STEP arrives 3 steps late: the stop cannot come earlier than that
    assert END_STEP + 3 + 2 <= stop <= END_STEP + 3 + 2 + 3 + 1


def test_sim_camera_delivers_delayed_pictures_with_capture_or_arrival_stamps():
    """``delay_s`` returns the newest exposure at or before now - delay; ``capture`` stamps say when it was
    taken, ``arrival`` stamps when it was read (the delay hidden)."""
    clock = {"t": 0.0}
    renders = []

    def render():  # the picture shows the step it was taken at
        renders.append(clock["t"])
        return np.full((4, 4, 3), round(clock["t"] * 30), np.uint8)

    cams = {mode: SimCamera("top", render, lambda: clock["t"], delay_s=0.1, stamp=mode)
            for mode in ("capture", "arrival")}
    got = {mode: [] for mode in cams}
    for i in range(10):
        clock["t"] = i / 30.0
        for mode, cam in cams.items():
            got[mode].append(cam.read())
    cap, arr = got["capture"], got["arrival"]
    for i in range(3, 10):
        assert cap[i].timestamp == pytest.approx((i - 3) / 30.0)  # the picture of three steps ago
        assert arr[i].image[0, 0, 0] == cap[i].image[0, 0, 0] == i - 3
    for i in range(4, 10):  # (before: the exposure at 0 still, first delivered at 0)
        assert arr[i].timestamp == pytest.approx(i / 30.0)
    assert [f.timestamp for f in cap[:4]] == [0.0] * 4 and [f.index for f in cap[3:6]] == [0, 1, 2]
    # a read at the same instant returns the same frame, rendered once
    assert cams["capture"].read() is cap[-1] and len(renders) == 2 * 10
    with pytest.raises(Exception, match="top_camera_delay_s"):
        SimCamera("top", render, lambda: 0.0, delay_s=-0.1)
