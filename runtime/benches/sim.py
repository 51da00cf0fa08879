"""``vitac bench sim``: simulated seconds per wall second, with and without rendering.

A scripted motion (the right TCP moves away from ``p_0`` along the object's true direction
at 60 mm/s with a small lateral wobble, re-solved by IK at the 30 Hz policy rate and
streamed at the 250 Hz servo rate) runs the full :class:`~vitac.runtime.sim.env.SimEnvironment`
step (robot lag, forward kinematics, mechanics). "With rendering" also reads both cameras at
30 Hz at 480x480 (top view and tactile image), as an episode recording does. Figures: the
real-time factor (unit ``"x"``, sim s per wall s; target >= 10x with rendering), the cost of
one servo step, and of one top and one tactile render [ms] at 480x480 and at training
sizes (top 224, tactile 120).
"""
from __future__ import annotations

import time

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise, time_calls
from vitac.runtime.sim.env import SimEnvironment
from vitac.runtime.sim.sim_config import SimConfig

__all__ = ["run", "scripted_episode"]

POLICY_RATE_HZ = 30.0
SPEED_MPS = 0.06


def scripted_episode(env: SimEnvironment, duration_s: float, render: bool) -> tuple[float, list[float]]:
    """Run the scripted motion for ``duration_s`` sim seconds; returns (wall s, per-step ms)."""
    kin, world = env.kinematics, env.world
    target = env.start_tcp_poses()["right"].copy()
    direction = world.layout.direction
    q = env.q_start.copy()
    steps_per_action = max(1, int(round(1.0 / (POLICY_RATE_HZ * env.servo_period))))
    n_steps = int(round(duration_s / env.servo_period))
    step_ms: list[float] = []
    t_start = time.perf_counter()
    for i in range(n_steps):
        if i % steps_per_action == 0:
            t = env.time_s
            target[:3, 3] = (env.start_tcp_poses()["right"][:3, 3] + SPEED_MPS * t * direction
                             + np.array([0.0, 0.0, 0.002 * np.sin(2.0 * t)]))
            q = kin.solve_ik({"right": target}, q).q
            env.robot.command_joints(q)
            if render:
                env.cameras["top"].read()
                env.cameras["tactile"].read()
        t0 = time.perf_counter()
        env.step_servo()
        step_ms.append((time.perf_counter() - t0) * 1e3)
    return time.perf_counter() - t_start, step_ms


def run(options: BenchOptions) -> BenchReport:
    """Real-time factors with and without rendering, per-step and per-render costs."""
    config = SimConfig()
    duration = 1.0 if options.quick else 4.0
    repeats = options.n(3, 1)
    env = SimEnvironment("shoelace", seed=0, config=config)
    report = BenchReport("sim", config={
        "object": "shoelace", "servo_rate_hz": config.robot.servo_rate_hz, "render_rate_hz": POLICY_RATE_HZ,
        "top_size_px": list(config.top_size_px), "tactile_size_px": [config.pad.image_width_px,
                                                                       config.pad.image_height_px],
        "episode_s": duration, "repeats": repeats, "speed_mps": SPEED_MPS,
        "target_realtime_factor_render_480": 10.0})
    scripted_episode(env, 0.2, render=True)  # warm-up: caches, IK, renderers
    for render in (False, True):
        factors, steps = [], []
        for r in range(repeats):
            env.reset(r)
            wall, step_ms = scripted_episode(env, duration, render)
            factors.append(duration / wall)
            steps += step_ms
        tag = "render_480" if render else "no_render"
        report.results.append(summarise(f"realtime_factor_{tag}", factors, "x"))
        if not render:
            report.results.append(summarise("servo_step", steps, "ms"))
    env.reset(0)
    scripted_episode(env, 0.5, render=False)
    n = options.n(300, 50)

    def top() -> None:
        env.world.steps += 1
        env.world.render_top()

    def tactile() -> None:
        env.world.steps += 1
        env.world.render_tactile()

    top_ms, tactile_ms = time_calls(top, n), time_calls(tactile, n)
    report.results.append(summarise("render_top_480", top_ms, "ms"))
    report.results.append(summarise("render_tactile_480", tactile_ms, "ms"))
    # training-size renders (collection at smaller images)
    small = SimEnvironment("towel", seed=0, config=config.model_copy(
        update={"pad": config.pad.resized(120, 120), "top_size_px": (224, 224)}))

    def top_small() -> None:
        small.world.steps += 1
        small.world.render_top()

    def tactile_small() -> None:
        small.world.steps += 1
        small.world.render_tactile()

    report.results.append(summarise("render_top_224", time_calls(top_small, n), "ms"))
    report.results.append(summarise("render_tactile_120", time_calls(tactile_small, n), "ms"))
    # the same factor from median costs: robust to a contended machine's preemptions
    step_med = next(r["median"] for r in report.results if r["name"] == "servo_step")
    per_sim_s = (config.robot.servo_rate_hz * step_med
                 + POLICY_RATE_HZ * (float(np.median(top_ms)) + float(np.median(tactile_ms)))) * 1e-3
    report.results.append(figure("realtime_factor_render_480_from_medians", 1.0 / per_sim_s, "x",
                                 note="1 / (250 median steps + 30 median top and tactile renders)"))
    return report
