"""Simulated environment: start grasp by IK, servo stepping, cameras, joint-limit collisions, determinism."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.sim.env import SimEnvironment
from vitac.runtime.transforms import rotation_angle_between


@pytest.fixture(scope="module")
def kin() -> YumiKinematics:
    return YumiKinematics()


def _trace(env: SimEnvironment, duration_s: float, speed: float = 0.08) -> None:
    """Scripted straight motion of the right TCP along the true direction, IK at 30 Hz."""
    start = env.start_tcp_poses()["right"]
    target = start.copy()
    q = env.q_start.copy()
    n = int(round(duration_s / env.servo_period))
    for i in range(n):
        if i % 8 == 0:
            target[:3, 3] = start[:3, 3] + speed * env.time_s * env.world.layout.direction
            q = env.kinematics.solve_ik({"right": target}, q).q
            env.robot.command_joints(q)
        env.step_servo()
        if not env.truth().holding:
            break


def test_start_grasp_by_ik_matches_the_world_start_poses(kin):
    """Both TCPs reach the world's start poses, the contact is centred, grippers rest on the object."""
    env = SimEnvironment("cable", seed=3, kinematics=kin)
    tcp = env.tcp_poses()
    for arm, want in env.start_tcp_poses().items():
        assert np.linalg.norm(tcp[arm][:3, 3] - want[:3, 3]) < 1e-4
        assert rotation_angle_between(tcp[arm][:3, :3], want[:3, :3]) < 1e-3
    t = env.truth()
    assert t.contact_present and t.holding and t.collision is None
    assert np.linalg.norm(t.contact_uv_px - env.pad.centre_px) < 0.004 * env.pad.p2m
    assert np.allclose(env.robot.read_state().gripper, env.preset.thickness_m)
    assert np.allclose(env.p0, tcp["left"][:3, 3])


def test_step_servo_advances_robot_world_and_cameras_together(kin):
    """One step advances sim time by the servo period; cameras stamp frames with it and count new ones."""
    env = SimEnvironment("towel", seed=1, kinematics=kin)
    top = env.cameras["top"]
    f0 = top.read()
    assert top.read() is f0 and f0.timestamp == 0.0 and f0.index == 0
    env.step_servo()
    f1 = top.read()
    assert env.time_s == pytest.approx(env.servo_period) == env.robot.read_state().timestamp
    assert f1.index == 1 and f1.timestamp == env.time_s
    tac = env.cameras["tactile"].read().image
    assert tac.shape == (env.pad.image_height_px, env.pad.image_width_px, 3)
    assert f1.image.shape == (env.config.top_size_px[1], env.config.top_size_px[0], 3)


def test_whole_object_is_traceable_within_reach(kin):
    """A straight scripted trace along the true direction reaches the end of the longest object by IK."""
    env = SimEnvironment("towel", seed=2, kinematics=kin)
    best = 0.0
    start = env.start_tcp_poses()["right"]
    q = env.q_start.copy()
    for s in np.linspace(0.0, env.preset.length_m - env.config.start_arc_length_m, 12):
        target = start.copy()
        target[:3, 3] += s * env.world.layout.direction
        res = env.kinematics.solve_ik({"right": target}, q)
        assert res.success, f"IK fails {s:.3f} m along the object"
        q = res.q
        best = s
    assert best + env.config.start_arc_length_m == pytest.approx(env.preset.length_m)


def test_a_straight_trace_over_traces_at_the_end(kin):
    """Tracing without stopping loses the object at its end (over-tracing), past 95 % of L."""
    env = SimEnvironment("shoelace", seed=4, kinematics=kin)
    _trace(env, 8.0, speed=0.1)
    t = env.truth()
    assert t.over_traced and not t.dropped and t.collision is None
    assert t.arc_length_m / t.length_m > 0.95


def test_joint_limit_command_is_a_collision(kin):
    """Commanding a joint beyond its limit is clipped and reported as a joint_limit collision."""
    env = SimEnvironment("rope", seed=5, kinematics=kin)
    q = env.q_start.copy()
    q[8] = kin.upper[8] + 0.2
    sent = env.robot.command_joints(q)
    assert sent[8] == kin.upper[8]
    env.step_servo()
    assert env.truth().collision == "joint_limit" and "yumi_joint_2_r" in env.truth().event


def test_same_seed_and_commands_give_identical_episodes(kin):
    """Two environments with one seed and the same commands give identical truth and frames; reset too."""
    outs = []
    for _ in range(2):
        env = SimEnvironment("napkin", seed=9, kinematics=kin)
        _trace(env, 0.5)
        outs.append((env.truth(), env.cameras["top"].read().image, env.cameras["tactile"].read().image))
    env.reset(9)
    _trace(env, 0.5)
    outs.append((env.truth(), env.cameras["top"].read().image, env.cameras["tactile"].read().image))
    for t, top, tac in outs[1:]:
        assert t.arc_length_m == outs[0][0].arc_length_m and t.offset_m == outs[0][0].offset_m
        assert np.array_equal(top, outs[0][1]) and np.array_equal(tac, outs[0][2])


def test_a_sim_episode_runs_where_torch_cannot_be_imported(torch_free):
    """Environment, stepping and both cameras work in a process where torch is unimportable."""
    proc = torch_free(
        """
        import numpy as np
        from vitac.runtime.sim.env import SimEnvironment
        env = SimEnvironment("cloth", seed=0)
        q = env.q_start.copy()
        target = env.start_tcp_poses()["right"].copy()
        for i in range(250):
            if i % 8 == 0:
                target[:3, 3] += 0.06 * 8 * env.servo_period * env.world.layout.direction
                q = env.kinematics.solve_ik({"right": target}, q).q
                env.robot.command_joints(q)
                env.cameras["top"].read(); env.cameras["tactile"].read()
            env.step_servo()
        t = env.truth()
        print("ok", t.holding, round(t.arc_length_m, 3))
        """
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("ok True")
