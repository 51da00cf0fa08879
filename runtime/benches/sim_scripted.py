"""The scripted open-loop motion of ``vitac bench sim`` and its environment factory, for either engine.

:func:`make_environment` builds a :class:`~vitac.runtime.sim.env.SimEnvironment`
(``geometric``) or a :class:`~vitac.runtime.sim.mujoco.env.MujocoEnvironment` (``mujoco``)
with both cameras at one square size; :func:`scripted_episode` drives it without feedback
and times each servo step and each camera read (:class:`EpisodeTiming`). The worker
processes of :mod:`vitac.runtime.benches.sim_parallel` run the same episodes.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from vitac.runtime.errors import SimError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.sim.sim_config import SimConfig

__all__ = ["EpisodeTiming", "make_environment", "scripted_episode", "ENGINES", "POLICY_RATE_HZ", "SPEED_MPS",
           "steps_per_action"]

#: the simulator engines (``SimConfig.engine``)
ENGINES = ("geometric", "mujoco")
#: nominal rate of the scripted actions (IK) and camera reads [Hz]
POLICY_RATE_HZ = 30.0
#: tracing speed of the right TCP along the object [m/s]
SPEED_MPS = 0.06
#: vertical wobble of the path: amplitude [m], angular frequency [rad/s]
WOBBLE_M, WOBBLE_RAD_S = 0.002, 2.0


@dataclasses.dataclass
class EpisodeTiming:
    """Wall-clock costs of one scripted episode.

    Attributes:
        wall_s: the whole episode [s] (less the untimed truth samples).
        step_ms: each servo step [ms].
        top_ms, tactile_ms: each top / tactile camera read that rendered [ms] (empty without rendering).
        holding: per servo step, whether the object was pinched (``truth().holding`` sampled at
            each action, not timed).
    """

    wall_s: float
    step_ms: list[float]
    top_ms: list[float]
    tactile_ms: list[float]
    holding: list[bool]


def make_environment(engine: str, object_name: str, size_px: int, seed: int = 0,
                     kinematics: YumiKinematics | None = None):
    """A ``SimEnvironment`` or ``MujocoEnvironment`` (``engine``) with both cameras at ``size_px`` square [px].

    Raises:
        SimError: an unknown engine or object; ``mujoco`` missing or unable to render.
    """
    if engine not in ENGINES:
        raise SimError(f"unknown simulator engine {engine!r}; expected one of {ENGINES}")
    base = SimConfig(engine=engine)
    config = base.model_copy(update={"pad": base.pad.resized(size_px, size_px), "top_size_px": (size_px, size_px)})
    if engine == "mujoco":
        from vitac.runtime.sim.mujoco.env import MujocoEnvironment

        return MujocoEnvironment(object_name, seed=seed, config=config, kinematics=kinematics)
    from vitac.runtime.sim.env import SimEnvironment

    return SimEnvironment(object_name, seed=seed, config=config, kinematics=kinematics)


def steps_per_action(servo_period_s: float) -> int:
    """Servo steps per scripted action (IK and camera reads): ``round(1 / (30 Hz * period))``."""
    return max(1, int(round(1.0 / (POLICY_RATE_HZ * servo_period_s))))


def scripted_episode(env, duration_s: float, render: bool) -> EpisodeTiming:
    """Run the scripted motion on ``env`` (either engine) for ``duration_s`` sim seconds [s].

    Target of the right TCP at sim time ``t``: ``x(t) = x_start + v t d + (0, 0, a sin(w t))``
    with ``v`` = 60 mm/s, ``d`` the object's true direction, ``a`` = 2 mm, ``w`` = 2 rad/s;
    IK every ``round(servo rate / 30 Hz)`` servo steps (8 at 250 Hz: 31.25 Hz), joint commands
    held for the steps between; with ``render`` both cameras are read right after each IK.
    """
    kin = env.kinematics
    start = env.start_tcp_poses()["right"]
    target = start.copy()
    direction = np.asarray(env.describe()["direction"], dtype=float)
    q = env.q_start.copy()
    n_per_action = steps_per_action(env.servo_period)
    n_steps = int(round(duration_s / env.servo_period))
    top, tactile = env.cameras["top"], env.cameras["tactile"]
    step_ms: list[float] = []
    top_ms: list[float] = []
    tactile_ms: list[float] = []
    holding: list[bool] = []
    pinched = True
    wall_truth = 0.0
    t_start = time.perf_counter()
    for i in range(n_steps):
        if i % n_per_action == 0:
            t0 = time.perf_counter()
            pinched = bool(env.truth().holding)
            wall_truth += time.perf_counter() - t0
            t = env.time_s
            wobble = np.array([0.0, 0.0, WOBBLE_M * np.sin(WOBBLE_RAD_S * t)])
            target[:3, 3] = start[:3, 3] + SPEED_MPS * t * direction + wobble
            q = kin.solve_ik({"right": target}, q).q
            env.robot.command_joints(q)
            if render:
                for cam, out in ((top, top_ms), (tactile, tactile_ms)):
                    t0 = time.perf_counter()
                    cam.read()
                    out.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        env.step_servo()
        step_ms.append((time.perf_counter() - t0) * 1e3)
        holding.append(pinched)
    return EpisodeTiming(time.perf_counter() - t_start - wall_truth, step_ms, top_ms, tactile_ms, holding)
