"""The scripted expert behind the :class:`~vitac.runtime.policy_base.Policy` interface: :class:`ExpertPolicy`.

The tracing controller runs it closed-loop like a learned model: each ``predict`` is one
expert step (:class:`~vitac.runtime.sim.expert.TactileServoExpert`), returned as a chunk
extrapolated from the current command; its completion comes from the expert's "eyes" (the
simulator's ground truth of the arc position).
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.errors import InputError
from vitac.runtime.policy_base import Policy, PolicyOutput
from vitac.runtime.sim.expert import TactileServoExpert
from vitac.runtime.sim.expert_config import ExpertConfig
from vitac.runtime.spaces import split_cartesian
from vitac.runtime.transforms import matrix_to_pose, pose_to_matrix, rotation_about_axis

__all__ = ["ExpertPolicy"]


class ExpertPolicy(Policy):
    """The expert behind the :class:`~vitac.runtime.policy_base.Policy` interface.

    ``predict`` runs one expert step on the tactile image and returns a ``chunk_size``-step
    chunk that extrapolates the current command at constant velocity (the expert re-plans at
    every call, so execute only the first few actions); the completion of the chunk comes from
    the expert's "eyes" (ground truth through ``arc_true``). The top image is not used.

    The expert is meant to be called at every control step (its delays count calls). When the
    caller executed several actions of a chunk between calls, the measured right TCP in
    ``state`` is ahead of the expert's last target; if they differ by more than
    :attr:`reanchor_distance_m` (or three steps of motion) the expert continues from the
    measured pose instead, so it never commands the arm back.

    Args:
        expert: the :class:`TactileServoExpert`.
        arc_true: callable returning the ground-truth arc position of the contact [m].
        start: callable returning ``(seed, transform_tcp_to_world, gripper, p0, length_m)`` for
            :meth:`TactileServoExpert.reset`, called at the first predict after :meth:`reset`.
        chunk_size: actions per chunk (k).
        clock: callable returning the observation time [s] (the sim clock); default: calls
            counted at ``fps``.
    """

    state_space = "cartesian"
    #: measured-vs-target distance above which the expert re-anchors at the measured pose [m].
    reanchor_distance_m: float = 0.002

    def __init__(self, expert: TactileServoExpert, arc_true: Callable[[], float],
                 start: Callable[[], tuple], chunk_size: int = 10, clock: Callable[[], float] | None = None):
        if chunk_size < 1:
            raise InputError("chunk_size", ">= 1", repr(chunk_size))
        self.expert, self.arc_true, self.start, self.clock = expert, arc_true, start, clock
        self.chunk_size = int(chunk_size)
        self.fps = expert.config.fps
        self._fresh = True

    @classmethod
    def for_environment(cls, env, seed: int, config: ExpertConfig | None = None, chunk_size: int = 10,
                        extractor: ContactExtractor | None = None) -> "ExpertPolicy":
        """The expert policy for a :class:`~vitac.runtime.sim.env.SimEnvironment`.

        Its "eyes" read ``env.truth().arc_length_m``, its clock is ``env.time_s``; it restarts
        from the environment's measured TCP poses (``env.tcp_poses()``), commanding squeezed
        grippers (opening 0).

        Args:
            env: the simulated environment (its tactile camera renders at ``env.pad``'s size).
            seed: the expert's seed (imperfection draws).
            config: expert parameters.
            chunk_size: actions per chunk.
            extractor: contact extractor (default: the project's defaults).
        """
        expert = TactileServoExpert(env.pad, env.transform_pad_to_tcp, config, extractor)
        return cls(expert, lambda: env.truth().arc_length_m,
                   lambda: (seed, env.tcp_poses(), np.zeros(2), env.p0, env.preset.length_m), chunk_size,
                   clock=lambda: env.time_s)

    def reset(self) -> None:
        """Forget the episode; the next predict restarts the expert from the current poses."""
        self._fresh = True

    def predict(self, state: np.ndarray, top: np.ndarray, tactile: np.ndarray) -> PolicyOutput:
        """Chunk (k, 16) and completion (k,) from the tactile image; ``state`` (16,) cartesian."""
        ee, _ = split_cartesian(np.asarray(state, dtype=float))   # validates the (16,) state
        if self._fresh:
            self.expert.reset(*self.start())
            self._fresh = False
        measured = pose_to_matrix(ee[7:14])
        target = self.expert.targets["right"]
        gap = float(np.linalg.norm(measured[:3, 3] - target[:3, 3]))
        if not self.expert.stopped and gap > max(self.reanchor_distance_m, 3 * self.expert.speed * self.expert.dt):
            self.expert.targets["right"] = measured
        ex = self.expert
        cmd = ex.step(tactile, float(self.arc_true()), None if self.clock is None else float(self.clock()))
        k, dt = self.chunk_size, ex.dt
        actions = np.repeat(cmd.action[None, :], k, axis=0)
        completion = np.full(k, cmd.completion)
        if not cmd.stopped:
            # extrapolate at constant velocity until the arc the expert believes it reaches
            # hits its stop point; hold there (completion 1) for the rest of the chunk
            right = cmd.transform_tcp_to_world["right"]
            normal = (right[:3, :3] @ ex.transform_pad_to_tcp[:3, :3])[:, 2]
            for i in range(1, k):
                arc_i = ex.arc_estimate + ex.speed * dt * i
                if arc_i >= ex.stop_arc_m:
                    actions[i:] = actions[i - 1]
                    completion[i:] = 1.0
                    break
                m = right.copy()
                m[:3, 3] += cmd.velocity * dt * i
                m[:3, :3] = rotation_about_axis(normal, cmd.yaw_rate * dt * i) @ right[:3, :3]
                actions[i, 7:14] = matrix_to_pose(m)
                completion[i] = min(arc_i / ex.stop_arc_m, 0.99)
        return PolicyOutput(actions=actions.astype(np.float64), completion=completion.astype(np.float64))
