"""The scripted expert on the MuJoCo engine: per-engine settings, the closed loop, collection (issue 17)."""
from __future__ import annotations

import os

import numpy as np
import pytest

from vitac.runtime.contact import Contact, ContactExtractor
from vitac.runtime.errors import ConfigError
from vitac.runtime.sim.expert import TactileServoExpert
from vitac.runtime.sim.expert_config import ExpertConfig, expert_config_for
from vitac.runtime.tactile import TactilePad


class _FixedContact:
    """An extractor that always sees the same contact (a persistent offset and tilt across the pad)."""

    def __init__(self, pad: TactilePad, offset_m: float, angle_rad: float = 0.0):
        u, v = pad.centre_px + np.array([0.0, offset_m]) * pad.p2m
        self.contact = Contact(u=float(u), v=float(v), angle_rad=angle_rad, major_px=40.0, minor_px=8.0,
                               area_px=250.0, method="ellipse")

    def extract(self, image: np.ndarray) -> Contact:
        return self.contact


def _lateral_speeds(config: ExpertConfig, offset_m: float, frames: int) -> list[float]:
    pad = TactilePad()
    expert = TactileServoExpert(pad, np.eye(4), config, _FixedContact(pad, offset_m))
    start = np.eye(4)
    start[:3, 3] = (0.3, 0.0, 0.1)
    expert.reset(0, {"left": np.eye(4), "right": start}, np.zeros(2), np.zeros(3), 0.4)
    image = np.zeros((pad.image_height_px, pad.image_width_px, 3), np.uint8)
    out = []
    for _ in range(frames):
        cmd = expert.step(image, 0.06)
        v_axis = cmd.transform_tcp_to_world["right"][:3, 1]  # pad = TCP here: v is the TCP's y
        out.append(float(cmd.velocity @ v_axis))
    return out


def test_geometric_engine_keeps_the_default_expert():
    """The geometric engine's expert is ExpertConfig() unchanged; the MuJoCo one slides slower with an integral."""
    assert expert_config_for("geometric") == ExpertConfig()
    mj = expert_config_for("mujoco")
    assert mj.speed_mps[1] < ExpertConfig().speed_mps[0] and mj.centre_integral_per_s2 > 0
    assert expert_config_for("mujoco", hold_s=1.0).hold_s == 1.0
    # the MuJoCo expert keeps the deployed controller's capsule margin, and its height floor
    # keeps the fingertips that margin above the table
    from vitac.runtime.control.config import ControllerConfig
    from vitac.runtime.sim.sim_config import SimConfig

    assert mj.safety_margin_m == ControllerConfig().collision_margin_m
    assert mj.min_tcp_height_m - SimConfig().fingertip_length_m >= mj.safety_margin_m
    # the rods are traced low along the table, the hems from higher up; the geometric engine has no floor
    assert expert_config_for("mujoco", "2d").min_tcp_height_m > mj.min_tcp_height_m == 0.021
    assert expert_config_for("geometric", "2d") == ExpertConfig()
    with pytest.raises(ConfigError, match="kind"):
        expert_config_for("mujoco", "3d")
    with pytest.raises(ConfigError, match="engine"):
        expert_config_for("bullet")


def test_offset_integral_leads_a_persistent_drift_up_to_the_lateral_limit():
    """A constant 4 mm offset: PD gives a constant correction; the integral grows it, saturated at the limit."""
    quiet = dict(lateral_noise_mps=(0.0, 0.0), yaw_noise_rad_s=0.0, centre_deadband_m=(0.0, 0.0),
                 centre_gain_per_s=(2.0, 2.0), max_lateral_speed_mps=0.03)
    pd = _lateral_speeds(ExpertConfig(**quiet), 0.004, 30)
    pid = _lateral_speeds(ExpertConfig(**quiet, centre_integral_per_s2=15.0), 0.004, 30)
    np.testing.assert_allclose(pd[5:], pd[5], rtol=1e-9)
    assert pd[5] == pytest.approx(2.0 * 0.004, rel=1e-6)
    assert all(b >= a - 1e-12 for a, b in zip(pid, pid[1:])) and pid[10] > pd[10] + 1e-3
    assert max(pid) == pytest.approx(0.03, rel=1e-6)  # the sum is clipped at max_lateral_speed_mps


def _targets(config: ExpertConfig, start: np.ndarray, offset_m: float, angle_rad: float, frames: int) -> list:
    pad = TactilePad()
    expert = TactileServoExpert(pad, np.eye(4), config, _FixedContact(pad, offset_m, angle_rad))
    expert.reset(0, {"left": np.eye(4), "right": start}, np.zeros(2), np.zeros(3), 0.4)
    image = np.zeros((pad.image_height_px, pad.image_width_px, 3), np.uint8)
    return [expert.step(image, 0.06).transform_tcp_to_world["right"] for _ in range(frames)]


def test_table_floor_and_yaw_bound_hold_on_the_commanded_pose():
    """With the MuJoCo bounds the target never goes below the floor nor yaws past the limit; without, it does."""
    start = np.eye(4)
    start[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # pad v = world -z (down)
    start[:3, 3] = (0.3, 0.0, 0.06)
    quiet = dict(lateral_noise_mps=(0.0, 0.0), yaw_noise_rad_s=0.0, centre_deadband_m=(0.0, 0.0))

    def yaw(t: np.ndarray) -> float:
        return float(np.arccos(np.clip((np.trace(t[:3, :3] @ start[:3, :3].T) - 1.0) / 2.0, -1.0, 1.0)))

    free = _targets(ExpertConfig(**quiet), start, 0.004, 0.5, 60)
    bound = _targets(ExpertConfig(**quiet, min_tcp_height_m=0.05, max_yaw_deviation_rad=0.35), start, 0.004, 0.5, 60)
    assert min(t[2, 3] for t in free) < 0.045 and max(yaw(t) for t in free) > 0.5
    assert min(t[2, 3] for t in bound) >= 0.05 - 1e-12
    assert max(yaw(t) for t in bound) <= 0.35 + 1e-9
    assert yaw(bound[-1]) == pytest.approx(0.35, abs=1e-6)


def _mujoco():
    os.environ.setdefault("MUJOCO_GL", "egl")
    return pytest.importorskip("mujoco")


class _Recorder:
    """The writer interface run_expert_episode uses, keeping the commanded right TCP and the truth per frame."""

    def __init__(self):
        self.actions, self.sims = [], []

    def set_tactile_reference(self, image):
        self.reference = image

    def add_event(self, *args, **kwargs):
        pass

    def append(self, **frame):
        self.actions.append(np.asarray(frame["action"], dtype=float))
        self.sims.append(frame["sim"])


@pytest.mark.parametrize("seed", [0, 1])
def test_expert_slides_the_cable_through_the_fingers_on_mujoco(seed):
    """A 1 s trace on the MuJoCo cable: still held, the arc advancing by 30-130 % of the commanded TCP path
    (about half here: in that first second the pad also moves down the hanging rod toward its floor)."""
    _mujoco()
    from vitac.runtime.sim.expert_episode import run_expert_episode
    from vitac.runtime.sim.sim_config import sim_config_for

    config = sim_config_for(96, 96).model_copy(update={"engine": "mujoco"})
    rec = _Recorder()
    run = run_expert_episode("cable", seed, config=config, writer=rec, record_top=False, max_duration_s=1.0)
    assert run.trial.reason == "time limit reached while holding"
    assert run.details["collision"] is None
    right = np.array([a[7:10] for a in rec.actions])          # commanded right TCP positions [m]
    p0 = np.asarray(rec.sims[0]["p0"], dtype=float)
    direction = right[0] - p0
    direction /= np.linalg.norm(direction)
    along = float((right[-1] - right[0]) @ direction)
    commanded = float(np.linalg.norm(np.diff(right, axis=0), axis=1).sum())  # the commanded TCP path [m]
    slid = run.details["final_arc_m"] - rec.sims[0]["arc_length_m"]
    assert commanded > 0.006
    print(f"seed {seed}: slid {slid * 1e3:.1f} mm, commanded {commanded * 1e3:.1f} mm ({along * 1e3:.1f} along p_0)")
    assert 0.3 * commanded <= slid <= 1.3 * commanded


def test_expert_traces_most_of_the_cable_on_mujoco():
    """A whole MuJoCo cable episode (seed 0, index 2): running low along the table, the expert
    keeps the cable for most of its length (it succeeds on this seed here; with the 50 mm
    floor the cable left the pinch at 20-40 % on every seed), within the controller's margin."""
    _mujoco()
    from vitac.runtime.sim.expert_episode import run_expert_episode
    from vitac.runtime.sim.seeds import episode_seed
    from vitac.runtime.sim.sim_config import sim_config_for

    config = sim_config_for(96, 96).model_copy(update={"engine": "mujoco"})
    run = run_expert_episode("cable", episode_seed(0, "cable", 2), config=config, record_top=False)
    print(run.trial)
    assert run.details["collision"] is None, run.details
    assert run.trial.completion_ratio >= 0.6, run.trial


def test_collect_on_mujoco_writes_a_valid_labelled_episode(tmp_path):
    """collect_episode(engine='mujoco'): a closed, readable file whose tactile frames show the contact."""
    _mujoco()
    from vitac.runtime.episode import Episode
    from vitac.runtime.sim.collect import collect_episode

    path = collect_episode("cable", 5, tmp_path, image_size=96, engine="mujoco")
    with Episode.open(path) as ep:
        assert ep.complete and len(ep) >= 10
        assert ep.meta.extra["sim_config"]["engine"] == "mujoco"
        assert ep.meta.extra["expert"]["config"] == expert_config_for("mujoco").model_dump(mode="json")
        assert ep.outcome is not None and ep.outcome["outcome"] in {
            "success", "object_dropping", "over_tracing", "robot_collision", "early_stopping"}
        extractor = ContactExtractor(reference=ep.tactile_reference)
        first = ep.image("tactile", 0)
        assert first.shape == (96, 96, 3)
        assert extractor.extract(first) is not None
        assert np.isfinite(ep.labels.contact_uv[0]).all()
        assert ep.sim["holding"][0] == 1.0


def test_cli_takes_the_engine_for_collect_and_expert_eval():
    """`vitac sim collect/expert-eval --engine mujoco` parse; the default stays geometric."""
    import argparse

    from vitac.runtime.sim import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert parser.parse_args(["expert-eval", "--engine", "mujoco"]).engine == "mujoco"
    assert parser.parse_args(["collect", "--out", "x"]).engine == "geometric"
    with pytest.raises(SystemExit):
        parser.parse_args(["collect", "--out", "x", "--engine", "bullet"])


def test_eval_cli_runs_the_onnx_policy_on_the_mujoco_engine(capsys):
    """`vitac eval --engine mujoco`: the trial runs on the physics engine (its config says so) and is classified."""
    _mujoco()
    import json

    from vitac.cli import main

    rc = main(["eval", "--engine", "mujoco", "--objects", "cable", "--trials", "1", "--max-duration", "0.4",
               "--json", "--no-progress"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["config"]["sim"] == {"engine": "mujoco"}
    assert doc["overall"]["n"] == 1 and doc["trials"][0]["object"] == "cable"
