"""Tests of the scripted tactile-servo expert (runtime/sim/expert*.py)."""
from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.errors import InputError
from vitac.runtime.evaluation.outcome import Outcome
from vitac.runtime.sim.env import SimEnvironment
from vitac.runtime.sim.expert import TactileServoExpert
from vitac.runtime.sim.expert_config import MAX_TCP_SPEED_MPS, ExpertConfig
from vitac.runtime.sim.expert_episode import run_expert_episode
from vitac.runtime.sim.expert_policy import ExpertPolicy
from vitac.runtime.sim.objects import SEEN_OBJECTS
from vitac.runtime.sim.seeds import episode_seed
from vitac.runtime.sim.sim_config import sim_config_for
from vitac.runtime.sim.world import TracingWorld
from vitac.runtime.transforms import rotation_about_axis

TACTILE_PX = 96


def _world(name: str = "shoelace", seed: int = 3) -> TracingWorld:
    return TracingWorld(name, sim_config_for(64, TACTILE_PX), seed)


def _expert(world: TracingWorld, seed: int = 0, **overrides) -> TactileServoExpert:
    expert = TactileServoExpert(world.pad, world.transform_pad_to_tcp, ExpertConfig(**overrides), ContactExtractor())
    expert.reset(seed, world.start_tcp_poses(), np.zeros(2), world.p0, world.preset.length_m)
    return expert


def _displace(world: TracingWorld, shift_v_m: float, turn_rad: float = 0.0) -> dict[str, np.ndarray]:
    """Move the right TCP by ``shift_v_m`` along the pad's v axis and turn it about the pad normal."""
    tcp = world.start_tcp_poses()
    right = tcp["right"].copy()
    r_pad = right[:3, :3] @ world.transform_pad_to_tcp[:3, :3]
    right[:3, 3] += shift_v_m * r_pad[:, 1]
    right[:3, :3] = rotation_about_axis(r_pad[:, 2], turn_rad) @ right[:3, :3]
    tcp["right"] = right
    world.step(0.004, tcp, np.full(2, world.preset.thickness_m))
    return tcp


def test_config_rejects_a_stop_margin_outside_the_final_fraction():
    """A stop margin reaching past the final 5 % is rejected at construction."""
    with pytest.raises(ValidationError, match="stop_margin_fraction"):
        ExpertConfig(stop_margin_fraction=(0.01, 0.06))


def test_config_rejects_speeds_beyond_the_paper_limit():
    """Mean speed plus modulation above 0.4 m/s is rejected at construction."""
    with pytest.raises(ValidationError, match="0.4 m/s"):
        ExpertConfig(speed_mps=(0.1, 0.35), speed_modulation=0.3)


def test_step_before_reset_raises():
    """Stepping an expert that was never reset raises InputError."""
    world = _world()
    expert = TactileServoExpert(world.pad, world.transform_pad_to_tcp)
    with pytest.raises(InputError):
        expert.step(world.render_tactile(), 0.06)


@pytest.mark.parametrize("shift", [0.004, -0.004])
def test_expert_moves_towards_the_imprint_seen_in_the_tactile_image(shift):
    """Moving the gripper across the object makes the expert move back toward it (from pixels only)."""
    world = _world()
    _displace(world, shift)
    truth = world.truth()
    assert abs(truth.offset_m) > 0.002  # the imprint really moved
    expert = _expert(world, lateral_noise_mps=(0.0, 0.0), centre_deadband_m=(0.0, 0.0))
    cmd = expert.step(world.render_tactile(), truth.arc_length_m)
    r_pad = cmd.transform_tcp_to_world["right"][:3, :3] @ world.transform_pad_to_tcp[:3, :3]
    lateral = float(cmd.velocity @ r_pad[:, 1])
    # the object lies at +offset along v: the gripper must move +v to centre it
    assert np.sign(lateral) == np.sign(truth.offset_m)
    assert abs(lateral) > 0.005


def test_expert_corrects_offset_and_tilt_in_closed_loop():
    """From a ~5 mm offset and a 0.1 rad tilt the expert brings the object back near the pad centre."""
    world = _world("cable", 5)
    tcp = _displace(world, -0.007, 0.1)
    start = world.truth()
    expert = _expert(world, seed=1, lateral_noise_mps=(0.0, 0.0), yaw_noise_rad_s=0.0)
    expert.targets = {a: t.copy() for a, t in tcp.items()}
    openings = np.full(2, world.preset.thickness_m)
    for _ in range(60):  # 2 s at 30 Hz, the TCP following its target exactly
        cmd = expert.step(world.render_tactile(), world.truth().arc_length_m)
        for _ in range(8):
            world.step(1 / 240, cmd.transform_tcp_to_world, openings)
    end = world.truth()
    assert end.holding
    assert abs(start.offset_m) > 0.004 and abs(start.angle_rad) > 0.06
    assert abs(end.offset_m) < 0.4 * abs(start.offset_m)
    assert abs(end.angle_rad) < 0.4 * abs(start.angle_rad)
    assert end.arc_length_m > start.arc_length_m + 0.05  # it kept tracing meanwhile


def test_expert_commands_respect_the_speed_limit_and_are_deterministic():
    """Commanded TCP speeds stay below 0.4 m/s, and the same seed gives the same commands."""
    runs = []
    for _ in range(2):
        world = _world("towel", 2)
        expert = _expert(world, seed=7, speed_mps=(0.29, 0.3), speed_modulation=0.3, lateral_noise_mps=(0.02, 0.02))
        speeds, actions = [], []
        for _ in range(30):
            cmd = expert.step(world.render_tactile(), world.truth().arc_length_m)
            speeds.append(np.linalg.norm(cmd.velocity))
            actions.append(cmd.action)
            for _ in range(8):
                world.step(1 / 240, cmd.transform_tcp_to_world, np.full(2, world.preset.thickness_m))
        assert max(speeds) <= MAX_TCP_SPEED_MPS + 1e-12
        runs.append(np.array(actions))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("name", SEEN_OBJECTS)
def test_expert_succeeds_closed_loop_on_seen_objects(name):
    """Through IK and the simulated robot, the expert traces each seen object to its end (2 seeds each)."""
    config = sim_config_for(64, TACTILE_PX)
    for index in range(2):
        run = run_expert_episode(name, episode_seed(0, name, index), config=config, record_top=False)
        assert run.trial.outcome is Outcome.SUCCESS, (name, index, run.trial.reason, run.details)
        assert run.details["ik_failures"] == 0
        assert run.trial.completion_ratio >= 0.95


def test_expert_policy_returns_a_valid_chunk():
    """Behind the Policy interface the expert returns a (k, 16) chunk and completions in [0, 1]."""
    env = SimEnvironment("cloth", 4, sim_config_for(64, TACTILE_PX))
    policy = ExpertPolicy.for_environment(env, seed=3, chunk_size=6)
    policy.reset()
    state = np.concatenate([env.ee_pose(), env.robot.read_state().gripper])
    tactile = env.cameras["tactile"].read().image
    for _ in range(15):  # past the start ramp (sim time runs, the robot holds still)
        out = policy.predict(state, np.zeros((64, 64, 3), np.uint8), tactile)
        env.step_for(1 / 30)
    assert out.actions.shape == (6, 16) and out.completion.shape == (6,)
    assert np.all((out.completion >= 0) & (out.completion <= 1)) and np.all(np.diff(out.completion) >= 0)
    np.testing.assert_allclose(np.linalg.norm(out.actions[:, 10:14], axis=1), 1.0, atol=1e-9)
    # the chunk moves the right TCP away from p0, the left TCP stays put
    right = out.actions[:, 7:10]
    assert np.linalg.norm(right[-1] - env.p0) > np.linalg.norm(right[0] - env.p0)
    np.testing.assert_allclose(out.actions[:, :7], np.repeat(out.actions[:1, :7], 6, axis=0))
    with pytest.raises(InputError):
        policy.predict(np.zeros(15), np.zeros((64, 64, 3), np.uint8), tactile)


def test_expert_policy_traces_closed_loop_executing_chunks():
    """Executing 5-action chunks of the expert policy through IK traces the shoelace to its end."""
    from vitac.runtime.sim.expert_episode import _interpolate_and_step
    from vitac.runtime.spaces import split_cartesian
    from vitac.runtime.transforms import pose_to_matrix

    env = SimEnvironment("shoelace", 8, sim_config_for(48, TACTILE_PX))
    kin = env.kinematics
    policy = ExpertPolicy.for_environment(env, seed=2, chunk_size=10)
    q_cmd, frame, done = env.q_start.copy(), 0, False
    while frame < 30 * 20 and not done:
        state = np.concatenate([env.ee_pose(), env.robot.read_state().gripper])
        out = policy.predict(state, np.zeros((48, 48, 3), np.uint8), env.cameras["tactile"].read().image)
        done = bool(out.completion[0] >= 1.0)
        for action in out.actions[:5]:
            ee, _ = split_cartesian(action)
            q_new = kin.solve_ik({"right": pose_to_matrix(ee[7:14])}, q_cmd).q
            frame += 1
            _interpolate_and_step(env, q_cmd, q_new, frame / 30.0)
            q_cmd = q_new
    truth = env.truth()
    assert done and truth.holding and truth.collision is None
    assert truth.arc_length_m >= 0.95 * truth.length_m


def test_a_target_inside_the_controllers_safety_margin_ends_the_demonstration_as_a_collision():
    """With ``safety_margin_m`` wider than the tracing start's 18-19 mm arm-to-arm clearance the
    first target is refused: a collision naming the capsule pair, before any motion is streamed;
    the engine's own margin (none on the geometric engine) lets the same episode succeed."""
    config = sim_config_for(64)
    seed = episode_seed(0, "cable", 0)
    wide = run_expert_episode("cable", seed, config=config, record_top=False,
                              expert_config=ExpertConfig(safety_margin_m=0.05))
    assert wide.trial.outcome is Outcome.ROBOT_COLLISION, wide.trial
    assert wide.frames == 1
    assert "capsule check" in wide.trial.reason and "left_link_5" in wide.trial.reason, wide.trial.reason
    assert "capsule check" in wide.details["collision"]
    ok = run_expert_episode("cable", seed, config=config, record_top=False,
                            expert_config=ExpertConfig(safety_margin_m=0.005))
    assert ok.trial.outcome is Outcome.SUCCESS, ok.trial
