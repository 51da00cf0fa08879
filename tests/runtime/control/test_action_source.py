"""Another action source (a leader-like one, no chunks, no completion) drives the same loop; subscribers get typed records."""
from __future__ import annotations

import numpy as np
from control_fixtures import HoldPolicy, sim_controller

from vitac.runtime.control import ControllerState, TraceParams
from vitac.runtime.control.action_source import ActionSource, SourceStep
from vitac.runtime.control.chunk_runner import StepAction
from vitac.runtime.control.step_record import Observation, RunEvent, StepRecord
from vitac.runtime.control.subscribers import RunSubscriber
from vitac.runtime.episode import Episode


class PushLeader(ActionSource):
    """A stand-in for a human leader: every step asks the right TCP to move ``speed_mps`` along +y
    from where it is measured; ready after ``align_steps`` priming calls; no completion."""

    name = "test-leader"
    state_space = "cartesian"
    fps = 30.0

    def __init__(self, speed_mps: float, align_steps: int = 3):
        self.speed_mps, self.align_steps = speed_mps, align_steps
        self.prime_calls = 0
        self.acted: list[int] = []

    def begin(self) -> None:
        self.prime_calls, self.acted = 0, []

    def prime(self, observation: Observation) -> SourceStep:
        self.prime_calls += 1
        return SourceStep(ready=self.prime_calls >= self.align_steps)

    def act(self, observation: Observation) -> SourceStep:
        self.acted.append(observation.step)
        action = observation.state_vector.astype(float).copy()
        action[8] += self.speed_mps / self.fps
        events = (RunEvent("info", "leader step", observation.time_s, {"step": observation.step}),) \
            if observation.step == 0 else ()
        return SourceStep(StepAction(observation.step, action, None, None, None, 0, 0, False), events=events)


class Collect(RunSubscriber):
    def __init__(self):
        self.records: list[StepRecord] = []
        self.events: list[RunEvent] = []

    def on_step(self, record: StepRecord) -> None:
        self.records.append(record)

    def on_event(self, event: RunEvent) -> None:
        self.events.append(event)


def test_a_leader_like_source_runs_the_same_clamp_ik_ruckig_path(tmp_path):
    """A source without chunks or completion: the run streams its targets, the 0.4 m/s clamp
    applies to its 2 m/s requests, the maximum duration stops it, and the episode names it."""
    # +y slides the right gripper round the holding one at the TCP guard's 50 mm; the capsule
    # collision check would (rightly) fault that (left_gripper vs right_link_5), so it is off here
    c = sim_controller(tmp_path, HoldPolicy(), config={"contact_lost_frames": 10 ** 6, "collision_margin_m": None})
    leader = PushLeader(speed_mps=2.0)
    s = c.run_episode(TraceParams(max_duration_s=0.5), timeout=60, source=leader)
    assert s.state == ControllerState.STOPPED and s.stop_reason == "max_duration"
    assert leader.prime_calls == 3 and leader.acted == list(range(len(leader.acted))) and s.steps == 15
    ep = Episode.open(s.path)
    assert ep.meta.extra["action_source"] == "test-leader" and "model" not in ep.meta.extra
    preds = ep.predictions
    assert np.all(preds["speed_clamped"][:-1] == 1.0)
    assert np.all(preds["tcp_speed_requested_mps"][:-1] > 0.4)  # every request over the cap ...
    assert np.all(np.isnan(preds["completion"])) and np.all(np.isnan(preds["chunk_serial"]))
    kinds = [e["kind"] for e in ep.events]
    assert "chunk" not in kinds and "info" in kinds
    right_y = ep.ee_pose[:, 8]
    travelled = right_y[-1] - right_y[0]
    assert 0.05 < travelled <= 0.4 * 0.5 + 1e-3  # moved, and never faster than the cap on average
    c.close()


def test_subscribers_receive_one_typed_record_per_recorded_step(tmp_path):
    """An extra subscriber sees a StepRecord for every episode frame, in step order, and every event."""
    c = sim_controller(tmp_path, HoldPolicy(drift=(0.0, -0.02, 0.0)))
    extra = Collect()
    s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=60, subscribers=[extra])
    ep = Episode.open(s.path)
    steps = [r.step for r in extra.records]
    assert len(steps) == len(ep) and steps == sorted(steps)
    assert all(isinstance(r, StepRecord) and r.observation.complete for r in extra.records)
    assert all(r.target is not None and r.action is not None for r in extra.records[1:])
    assert {"state"} <= {e.kind for e in extra.events}
    c.close()
