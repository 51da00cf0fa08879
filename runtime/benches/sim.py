"""``vitac bench sim``: real-time factors, step and render costs, episodes per hour, per simulator engine.

For each engine (``geometric``: the mechanism-level world of ``docs/simulator.md``;
``mujoco``: the physics engine of ``docs/simulator-mujoco.md``, issue 17) and for a 1D and a
2D object (``cable``, ``towel``), a scripted open-loop motion runs the full environment step
(:meth:`step_servo`: robot, kinematics, mechanics or physics, truth;
:mod:`vitac.runtime.benches.sim_scripted`): the right TCP moves away from its start along
the object's true direction (``describe()["direction"]``, which both engines report) at
60 mm/s with a 2 mm vertical wobble, re-solved by IK at the 30 Hz policy rate (every 8th
servo step: 31.25 Hz) and streamed at the 250 Hz servo rate. No feedback: on the MuJoCo
engine the object may slip out of the fingers, as a real one would; the costs are what is
measured.

Figures, named ``{engine}_{object}_...`` (each result also carries ``engine`` and ``object``):

- ``realtime_factor_no_render`` and ``realtime_factor_render_{S}`` [x]: sim s per wall s,
  without rendering and with both cameras read after each IK at ``S x S`` px (top view and
  tactile image), ``S`` in 96, 160, 480 (the issue-3 target: >= 10x at 480 on the geometric
  engine);
- ``servo_step`` [ms]: one servo period (no rendering); ``holding_fraction`` [fraction]: the
  share of those steps with the object pinched (``truth().holding``, sampled per action and
  not timed), and ``servo_step_holding`` / ``servo_step_free`` [ms] split by it (only the
  splits that occurred);
- ``render_top_{S}``, ``render_tactile_{S}`` [ms]: one camera read that renders;
- ``realtime_factor_render_480_from_medians`` [x]: ``1 / (250 step + 31.25 (top + tactile))``
  from the median costs [s], robust to a contended machine's preemptions;
- ``episodes_per_hour_2proc_96`` [episodes/h] and ``parallel_episode_wall_96`` [s]: short
  episodes (6 s sim, 2 s under ``--quick``) at 96 px in two worker processes at once, one
  thread each (:mod:`vitac.runtime.benches.sim_parallel`).

Engines: both by default; set ``VITAC_BENCH_SIM_ENGINES`` to a comma-separated subset
(``VITAC_BENCH_SIM_ENGINES=geometric vitac bench sim --quick``). By default an engine that
cannot run here (``mujoco`` without the ``sim`` extra or offscreen OpenGL) is skipped and the
reason recorded in the report's config; named in the variable, it is an error.
"""
from __future__ import annotations

import os

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise
from vitac.runtime.benches.sim_parallel import ParallelJob, parallel_episodes
from vitac.runtime.benches.sim_scripted import (ENGINES, POLICY_RATE_HZ, SPEED_MPS, EpisodeTiming, make_environment,
                                                scripted_episode, steps_per_action)
from vitac.runtime.errors import ConfigError, SimError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.sim.sim_config import SimConfig

__all__ = ["run", "scripted_episode", "make_environment", "bench_engines", "EpisodeTiming",
           "ENGINES", "ENGINES_ENV", "OBJECTS", "SIZES_PX"]

ENGINES_ENV = "VITAC_BENCH_SIM_ENGINES"
OBJECTS = ("cable", "towel")
SIZES_PX = (96, 160, 480)
PARALLEL_SIZE_PX = 96


def bench_engines(value: str | None = None) -> tuple[tuple[str, ...], bool]:
    """The engines to bench from ``value`` (default: ``$VITAC_BENCH_SIM_ENGINES``); and whether they were named.

    Raises:
        ConfigError: an unknown engine (names the variable, the value and the choices).
    """
    raw = os.environ.get(ENGINES_ENV, "") if value is None else value
    names = [n.strip().lower() for n in raw.split(",") if n.strip()]
    if not names:
        return ENGINES, False
    bad = [n for n in names if n not in ENGINES]
    if bad:
        raise ConfigError(ENGINES_ENV, raw, f"a comma-separated subset of {', '.join(ENGINES)}; unknown {bad}")
    return tuple(dict.fromkeys(names)), True


def _bench_object(report: BenchReport, engine: str, object_name: str, duration_s: float, repeats: int,
                  kinematics: YumiKinematics) -> None:
    """Append one engine's and object's real-time factors and costs to ``report``."""
    tag = {"engine": engine, "object": object_name}
    name = f"{engine}_{object_name}_"
    medians: dict[str, float] = {}
    for size in (None, *SIZES_PX):
        env = make_environment(engine, object_name, size or SIZES_PX[0], seed=0, kinematics=kinematics)
        scripted_episode(env, 0.2, render=size is not None)  # warm-up: caches, IK, renderers
        factors, steps, tops, tactiles, holding = [], [], [], [], []
        for r in range(repeats):
            env.reset(r)
            timing = scripted_episode(env, duration_s, render=size is not None)
            factors.append(duration_s / timing.wall_s)
            steps += timing.step_ms
            tops += timing.top_ms
            tactiles += timing.tactile_ms
            holding += timing.holding
        if size is None:
            report.results.append(summarise(name + "realtime_factor_no_render", factors, "x", **tag))
            report.results.append(summarise(name + "servo_step", steps, "ms", **tag))
            held = np.asarray(holding)
            report.results.append(figure(name + "holding_fraction", float(held.mean()), "fraction", **tag,
                                         note="share of the timed servo steps with the object pinched"))
            for flag, label in ((True, "holding"), (False, "free")):
                if np.any(held == flag):
                    report.results.append(summarise(name + f"servo_step_{label}", np.asarray(steps)[held == flag],
                                                    "ms", **tag))
            medians["step"] = float(np.median(steps))
            env.close()
            continue
        report.results.append(summarise(name + f"realtime_factor_render_{size}", factors, "x", **tag))
        report.results.append(summarise(name + f"render_top_{size}", tops, "ms", **tag))
        report.results.append(summarise(name + f"render_tactile_{size}", tactiles, "ms", **tag))
        medians[f"render_{size}"] = float(np.median(tops)) + float(np.median(tactiles))
        env.close()
    servo_hz = 1.0 / env.servo_period
    frame_hz = servo_hz / steps_per_action(env.servo_period)
    per_sim_s = (servo_hz * medians["step"] + frame_hz * medians["render_480"]) * 1e-3
    report.results.append(figure(name + "realtime_factor_render_480_from_medians", 1.0 / per_sim_s, "x", **tag,
                                 note=f"1 / ({servo_hz:.0f} median steps + {frame_hz:.2f} median top and "
                                      f"tactile renders at 480)"))


def _usable(engine: str, named: bool) -> str | None:
    """Why ``engine`` cannot run here (None: it can). Raises when it was named explicitly."""
    if engine != "mujoco":
        return None
    try:
        env = make_environment(engine, OBJECTS[0], SIZES_PX[0])
        env.cameras["top"].read()
        env.close()
    except SimError as exc:
        if named:
            raise
        return str(exc)
    return None


def run(options: BenchOptions) -> BenchReport:
    """Per engine and object: real-time factors without and with rendering, costs, episodes per hour."""
    engines, named = bench_engines()
    duration = 0.5 if options.quick else 2.0
    repeats = options.n(2, 1)
    episode_s = 2.0 if options.quick else 6.0
    per_worker = 1 if options.quick else 3
    skipped = {e: why for e in engines if (why := _usable(e, named)) is not None}
    engines = tuple(e for e in engines if e not in skipped)
    config = SimConfig()
    report = BenchReport("sim", config={
        "engines": list(engines), "skipped_engines": skipped, "objects": list(OBJECTS), "sizes_px": list(SIZES_PX),
        "servo_rate_hz": config.robot.servo_rate_hz, "render_rate_hz": POLICY_RATE_HZ, "speed_mps": SPEED_MPS,
        "episode_s": duration, "repeats": repeats, "parallel_workers": 2, "parallel_episode_s": episode_s,
        "parallel_episodes_per_worker": per_worker, "parallel_size_px": PARALLEL_SIZE_PX,
        "target_realtime_factor_render_480_geometric": 10.0})
    kinematics = YumiKinematics()
    for engine in engines:
        for object_name in OBJECTS:
            _bench_object(report, engine, object_name, duration, repeats, kinematics)
    if engines:
        jobs = [ParallelJob(e, o, PARALLEL_SIZE_PX) for e in engines for o in OBJECTS]
        for res in parallel_episodes(jobs, per_worker, episode_s, workers=2):
            tag = {"engine": res.job.engine, "object": res.job.object_name}
            name = f"{res.job.engine}_{res.job.object_name}_"
            report.results.append(figure(name + f"episodes_per_hour_2proc_{PARALLEL_SIZE_PX}", res.episodes_per_hour,
                                         "episodes/h", **tag, episodes=res.episodes, makespan_s=res.makespan_s,
                                         note=f"{res.episodes} episodes of {res.episode_s:g} s sim, "
                                              f"{res.workers} processes x 1 thread"))
            report.results.append(summarise(name + f"parallel_episode_wall_{PARALLEL_SIZE_PX}", res.episode_wall_s,
                                            "s", **tag))
    return report
