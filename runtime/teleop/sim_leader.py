"""The simulated leader: the scripted expert as an operator moving a virtual YuMi replica.

So that the whole teleoperation path (leader -> engage -> ramp-in -> clamp -> IK -> Ruckig ->
follower, haptics, recording) runs in the simulator and in CI. At the policy rate on the
sim clock the simulated operator looks at the follower (measured TCP poses, the tactile
image, the top view's end through the simulator's truth, all as
:class:`~vitac.runtime.sim.expert.TactileServoExpert` does, with its human-like reaction
delay and lateral noise) and decides where the follower should go; they move the replica
there: the replica's joints are the IK solution for the expert's target poses (warm-started
from the last, so the replica moves continuously), plus hand tremor (Gaussian, ``tremor_rad``
per joint, seeded). When the expert decides the trace is complete the operator is
:attr:`SimLeader.finished` (they would press *save*).

``misalignment_rad`` makes the replica read that much more on the right arm's first joint
than the operator's hand puts it (a replica off by a calibration error; the engage check's
test); ``drill`` replaces the expert by a scripted joint path
``drill(t) -> (14,) [rad]`` (e.g. an arm straightening towards a singular pose, the haptics
test).
"""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from vitac.runtime.spaces import cartesian_vector
from vitac.runtime.teleop.leader import Feedback, Leader, LeaderError, LeaderState
from vitac.runtime.transforms import pose_to_matrix

__all__ = ["SimLeader"]


class SimLeader(Leader):
    """The simulated operator's replica (module docstring).

    Args:
        plant: the :class:`~vitac.runtime.control.plant.SimPlant` (its current environment is used).
        seed: the operator's seed (expert imperfection draws, tremor).
        tremor_rad: standard deviation of the hand tremor per joint [rad].
        misalignment_rad: offset of right-arm joint 0 at the start [rad].
        drill: a scripted joint path instead of the expert, ``t [s] -> (14,)``.
        fps: the operator's decision rate [Hz].
    """

    name = "sim"
    kind = "joint"
    port = "sim"

    def __init__(self, plant, seed: int = 0, tremor_rad: float = 0.002, misalignment_rad: float = 0.0,
                 drill: Callable[[float], np.ndarray] | None = None, fps: float = 30.0):
        self.plant, self.seed = plant, int(seed)
        self.tremor_rad, self.misalignment_rad, self.drill, self.fps = tremor_rad, misalignment_rad, drill, fps
        self.connected = False
        self.feedback: list[tuple[float, Feedback]] = []

    def connect(self) -> None:
        if not hasattr(self.plant, "env"):
            raise LeaderError("sim", "the simulated leader needs the simulator plant")
        self.connected = True
        self.restart()

    def start_episode(self) -> None:
        self.restart()

    def restart(self, seed: int | None = None) -> None:
        """A new episode: the operator takes the replica, aligned with the follower as it is now."""
        from vitac.runtime.sim.expert_policy import ExpertPolicy

        if seed is not None:
            self.seed = int(seed)
        env = self.plant.env
        self._rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x7E1E]))
        self._expert = ExpertPolicy.for_environment(env, self.seed)
        state = env.robot.read_state()
        self._q = np.asarray(state.joint_positions, float).copy()
        self._grip = np.asarray(state.gripper, float).copy()
        self._t_last = -np.inf
        self._t0 = env.time_s
        self.finished = False

    def read(self) -> LeaderState:
        if not self.connected:
            raise LeaderError("sim", "not connected")
        env = self.plant.env
        now = float(env.time_s)
        if now - self._t_last >= 1.0 / self.fps - 1e-9:
            self._t_last = now
            self._decide(env, now)
        q = self._q + self._rng.normal(0.0, self.tremor_rad, 14) if self.tremor_rad else self._q.copy()
        q[7] += self.misalignment_rad
        return LeaderState(timestamp=now, joints=q, grippers=self._grip.copy(), deadman=True, raw=q.copy())

    def _decide(self, env, now: float) -> None:
        if self.drill is not None:
            self._q = np.asarray(self.drill(now - self._t0), float).copy()
            return
        kin = env.kinematics
        state = env.robot.read_state()
        measured = cartesian_vector(kin.ee_pose(state.joint_positions), state.gripper)
        out = self._expert.predict(measured, None, env.cameras["tactile"].read().image)
        action = np.asarray(out.actions[0], float)
        self.finished = self.finished or bool(self._expert.expert.stopped)
        targets = {"left": pose_to_matrix(action[0:7]), "right": pose_to_matrix(action[7:14])}
        result = kin.solve_ik(targets, self._q)
        if result.success:  # an unreachable wish: the operator's hand stays where it was
            self._q = result.q.copy()
        self._grip = action[14:16].copy()

    def send_feedback(self, feedback: Feedback) -> None:
        self.feedback.append((time.monotonic(), feedback))

    def disconnect(self) -> None:
        self.connected = False
