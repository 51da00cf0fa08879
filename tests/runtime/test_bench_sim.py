"""``vitac bench sim``: its figures and units per engine, the engine choice, the scripted motion."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.bench import BenchOptions
from vitac.runtime.benches import sim as sim_bench
from vitac.runtime.errors import ConfigError


def test_engines_default_to_both_and_parse_a_subset():
    """An empty variable means both engines; a named subset is kept in order without repeats."""
    assert sim_bench.bench_engines("") == (("geometric", "mujoco"), False)
    assert sim_bench.bench_engines(" MuJoCo , geometric,mujoco ") == (("mujoco", "geometric"), True)


def test_unknown_engine_is_a_config_error_naming_the_variable():
    """An unknown engine names the variable, the bad value and the choices."""
    with pytest.raises(ConfigError) as info:
        sim_bench.bench_engines("geometric,bullet")
    assert info.value.field == "VITAC_BENCH_SIM_ENGINES"
    assert "bullet" in str(info.value) and "mujoco" in str(info.value)


def test_environment_renders_both_cameras_at_the_requested_size():
    """make_environment sizes the top view and the tactile image to the asked square side."""
    env = sim_bench.make_environment("geometric", "towel", 160)
    assert env.cameras["top"].read().image.shape == (160, 160, 3)
    assert env.cameras["tactile"].read().image.shape == (160, 160, 3)


@pytest.mark.parametrize("engine", ["geometric", "mujoco"])
def test_scripted_motion_moves_the_right_tcp_along_the_object(engine):
    """After 0.5 s the right TCP has moved ~30 mm (60 mm/s, servo lag) along the object's true direction."""
    if engine == "mujoco":
        pytest.importorskip("mujoco")
    env = sim_bench.make_environment(engine, "cable", 96)
    start = env.tcp_poses()["right"][:3, 3].copy()
    timing = sim_bench.scripted_episode(env, 0.5, render=False)
    moved = env.tcp_poses()["right"][:3, 3] - start
    direction = np.asarray(env.describe()["direction"])
    assert 0.020 < float(moved @ direction) < 0.032
    assert np.linalg.norm(moved - (moved @ direction) * direction) < 0.004
    assert len(timing.step_ms) == len(timing.holding) == round(0.5 / env.servo_period) and not timing.top_ms
    assert timing.holding[0]  # the episode starts with the object pinched


def test_quick_bench_one_engine_reports_every_figure_with_its_unit(monkeypatch):
    """--quick on the geometric engine: per object every real-time factor, cost and a positive episodes/h."""
    monkeypatch.setenv("VITAC_BENCH_SIM_ENGINES", "geometric")
    report = sim_bench.run(BenchOptions(quick=True))
    assert report.config["engines"] == ["geometric"] and report.config["skipped_engines"] == {}
    by_name = {r["name"]: r for r in report.results}
    assert all(r["engine"] == "geometric" for r in report.results)
    for obj in ("cable", "towel"):
        p = f"geometric_{obj}_"
        expected = {p + "realtime_factor_no_render": "x", p + "servo_step": "ms",
                    p + "realtime_factor_render_480_from_medians": "x", p + "holding_fraction": "fraction",
                    p + "episodes_per_hour_2proc_96": "episodes/h", p + "parallel_episode_wall_96": "s"}
        for size in (96, 160, 480):
            expected.update({p + f"realtime_factor_render_{size}": "x", p + f"render_top_{size}": "ms",
                             p + f"render_tactile_{size}": "ms"})
        for name, unit in expected.items():
            assert by_name[name]["unit"] == unit, name
            assert by_name[name]["median"] > 0, name
            assert by_name[name]["object"] == obj
        assert by_name[p + "holding_fraction"]["median"] <= 1.0
        splits = [by_name[p + f"servo_step_{k}"] for k in ("holding", "free") if p + f"servo_step_{k}" in by_name]
        assert splits and all(r["unit"] == "ms" for r in splits)
        assert sum(r["n"] for r in splits) == by_name[p + "servo_step"]["n"]
        per_hour = by_name[p + "episodes_per_hour_2proc_96"]
        assert per_hour["episodes"] == 2 and per_hour["makespan_s"] > 0
        assert by_name[p + "parallel_episode_wall_96"]["n"] == 2
        # 0.5 s = 125 servo steps, a read every 8th (31.25 Hz): 16 per camera, each rendering
        assert by_name[p + "render_top_480"]["n"] == by_name[p + "render_tactile_480"]["n"] == 16
    assert not [n for n in by_name if not n.startswith(("geometric_cable_", "geometric_towel_"))]


def test_a_failing_worker_is_a_sim_error_naming_its_cause():
    """A worker that cannot build its environment makes parallel_episodes raise SimError with the cause."""
    from vitac.runtime.benches.sim_parallel import ParallelJob, parallel_episodes
    from vitac.runtime.errors import SimError

    with pytest.raises(SimError, match="no_such_object"):
        parallel_episodes([ParallelJob("geometric", "no_such_object")], 1, 0.1, workers=2)
    with pytest.raises(SimError, match="episodes >= 1"):
        parallel_episodes([ParallelJob("geometric", "cable")], 0, 0.1)


def test_an_engine_that_cannot_run_is_skipped_by_default_and_an_error_when_named(monkeypatch):
    """Without the sim extra the default run skips mujoco with the reason; naming it raises that reason."""
    from vitac.runtime.errors import SimError

    def no_mujoco(engine, *args, **kwargs):
        raise SimError("mujoco is not installed: pip install vitac-tracing[sim]")

    monkeypatch.setattr(sim_bench, "make_environment", no_mujoco)
    assert "vitac-tracing[sim]" in sim_bench._usable("mujoco", named=False)
    assert sim_bench._usable("geometric", named=True) is None
    with pytest.raises(SimError, match="sim"):
        sim_bench._usable("mujoco", named=True)
