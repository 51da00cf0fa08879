"""The MuJoCo engine: scene, servo tracking, grip force, physics-dependent outcomes, controller run, the pad camera."""
from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before the first import of mujoco (offscreen rendering)
mujoco = pytest.importorskip("mujoco")

from vitac.runtime.errors import SimError  # noqa: E402
from vitac.runtime.sim.mujoco.env import MujocoEnvironment  # noqa: E402
from vitac.runtime.sim.sim_config import SimConfig, sim_config_for  # noqa: E402

CONFIG = sim_config_for(96, 96)


@pytest.fixture(scope="module")
def env() -> MujocoEnvironment:
    return MujocoEnvironment("cable", seed=0, config=CONFIG)


def _move_right(env: MujocoEnvironment, offset: np.ndarray, speed_m_s: float) -> None:
    """Stream IK joint targets at the servo rate moving the right TCP by ``offset`` [m] at ``speed_m_s``."""
    kin = env.kinematics
    start = env.tcp_poses()
    q = env.robot.joint_positions()
    n = max(1, int(round(np.linalg.norm(offset) / speed_m_s / env.servo_period)))
    q_prev = q
    for k in range(1, n + 1):
        target = {a: t.copy() for a, t in start.items()}
        target["right"][:3, 3] += offset * k / n
        q = kin.solve_ik(target, q).q
        env.robot.command_joints(q, (q - q_prev) / env.servo_period)
        q_prev = q
        env.step_servo()
    env.robot.command_joints(q, np.zeros(14))


def _pad_normal_force(env: MujocoEnvironment, pad: str) -> float:
    """Total normal force [N] of the rod's contacts on one right finger pad."""
    m, d = env.model, env.data
    gid = m.geom(pad).id
    f6 = np.zeros(6)
    total = 0.0
    for i, c in enumerate(d.contact[:d.ncon]):
        rod = env.tracker.object_geoms
        if gid in (int(c.geom[0]), int(c.geom[1])) and (int(c.geom[0]) in rod or int(c.geom[1]) in rod):
            mujoco.mj_contactForce(m, d, i, f6)
            total += f6[0]
    return total


def test_scene_compiles_with_the_urdf_kinematics(env):
    """The compiled scene's TCPs are where the project's kinematics puts them, the object held."""
    fk = env.kinematics.forward(env.robot.joint_positions())
    for arm, t in env.tcp_poses().items():
        np.testing.assert_allclose(t[:3, 3], fk[arm][:3, 3], atol=1e-6)
        np.testing.assert_allclose(t[:3, :3], fk[arm][:3, :3], atol=1e-5)  # the rod's pull, settled
    truth = env.truth()
    assert truth.holding and truth.contact_present and truth.collision is None
    np.testing.assert_allclose(env.rod_points()[0], env.p0, atol=5e-4)


def test_joints_track_a_step_at_the_servo_rate(env):
    """A 0.05 rad step on every right-arm joint is reached within 2 mrad after 0.3 s, at rest."""
    env.reset(0)
    q0 = env.robot.joint_positions()
    target = q0.copy()
    target[7:] += 0.05
    env.robot.command_joints(target)
    env.step_for(0.3)
    state = env.robot.read_state()
    assert np.max(np.abs(state.joint_positions - target)) < 2e-3
    assert np.max(np.abs(state.joint_velocities)) < 0.05


def test_streamed_motion_tracks_within_a_millimetre(env):
    """Streaming IK targets with velocity feed-forward keeps the right TCP within 1 mm of the path."""
    env.reset(0)
    start = env.tcp_poses()["right"][:3, 3].copy()
    _move_right(env, np.array([0.0, 0.0, 0.03]), 0.05)
    reached = env.tcp_poses()["right"][:3, 3]
    assert np.linalg.norm(reached - (start + [0.0, 0.0, 0.03])) < 1e-3


@pytest.mark.parametrize("force_n", [1.5, 3.0])
def test_grip_force_is_what_was_set(force_n):
    """At rest the rod's normal contact force on each right pad equals the configured grip force (5 %)."""
    from vitac.runtime.sim.mujoco.config import MujocoConfig

    env = MujocoEnvironment("cable", seed=1, config=CONFIG, engine=MujocoConfig(grip_force_n=force_n))
    env.step_for(0.2)
    for pad in ("pad_r_a", "pad_r_b"):
        assert _pad_normal_force(env, pad) == pytest.approx(force_n, rel=0.05)


def test_pull_speed_changes_the_outcome(env):
    """Pulling 4 cm at 0.02 and 0.4 m/s through the closed gripper ends in different physical states."""
    finals = []
    for speed in (0.02, 0.4):
        env.reset(0)
        _move_right(env, 0.04 * env.nominal_direction, speed)
        env.step_for(0.3)
        finals.append((env.truth(), env.rod_points()))
    (t_slow, r_slow), (t_fast, r_fast) = finals
    differs = (abs(t_slow.arc_length_m - t_fast.arc_length_m) > 2e-3
               or t_slow.holding != t_fast.holding or np.max(np.linalg.norm(r_slow - r_fast, axis=1)) > 0.01)
    assert differs


def test_opening_the_gripper_drops_the_object(env):
    """Opening the right gripper to 30 mm: the rod leaves the pinch and the truth says dropped."""
    env.reset(0)
    env.robot.command_grippers(np.array([0.0, 0.03]))
    env.step_for(1.0)
    truth = env.truth()
    assert truth.dropped and not truth.holding and not truth.over_traced
    assert not truth.contact_present


def test_driving_the_fingers_into_the_table_is_a_collision(env):
    """Lowering the right TCP 0.14 m reports a right-arm table collision from the contacts."""
    env.reset(0)
    _move_right(env, np.array([0.0, 0.0, -0.14]), 0.2)
    env.step_for(0.1)
    assert env.truth().collision == "table_right"


def test_staged_scene_is_grasped_when_both_grippers_close_at_the_start():
    """Staged: the robot moves from ready to the start poses, closes, and the rod is pinched and held."""
    env = MujocoEnvironment("cable", seed=3, config=CONFIG)
    env.reset(3, staged=True)
    assert not env.truth().holding
    q0, q1 = env.robot.joint_positions(), env.q_start
    n = int(1.5 / env.servo_period)
    for k in range(1, n + 1):
        env.robot.command_joints(q0 + (0.5 - 0.5 * np.cos(np.pi * k / n)) * (q1 - q0))
        env.step_servo()
    env.step_for(0.2)
    assert not env.truth().holding  # open grippers: not yet grasped
    env.robot.command_grippers(np.zeros(2))
    env.step_for(1.0)
    truth = env.truth()
    assert truth.holding and truth.contact_present and truth.collision is None


def test_towel_hem_is_pinched_and_drops_when_released():
    """The towel (flex cloth of cloth.py): its hem starts pinched at the start arc and drops on opening."""
    env = MujocoEnvironment("towel", seed=0, config=CONFIG)
    env.step_for(0.3)
    truth = env.truth()
    assert truth.holding and truth.contact_present
    assert truth.arc_length_m == pytest.approx(CONFIG.start_arc_length_m, abs=0.01)
    env.robot.command_grippers(np.array([0.0, 0.03]))
    env.step_for(1.0)
    assert env.truth().dropped


def test_unknown_object_is_a_sim_error():
    """An unknown preset raises SimError listing the known ones."""
    with pytest.raises(SimError, match="unknown object preset"):
        MujocoEnvironment("kite", seed=0, config=CONFIG)


def test_engine_setting_selects_mujoco_in_the_plant():
    """SimConfig(engine='mujoco') makes SimPlant build a MujocoEnvironment."""
    from vitac.runtime.control.plant import SimPlant

    plant = SimPlant("cable", seed=0, sim_config=CONFIG.model_copy(update={"engine": "mujoco"}))
    assert isinstance(plant.env, MujocoEnvironment)
    assert SimConfig().engine == "geometric"


def test_rendered_cameras_show_the_scene(env):
    """Top and tactile images render offscreen (EGL); the tactile image differs from the untouched gel."""
    env.reset(0)
    top = env.cameras["top"].read().image
    tactile = env.cameras["tactile"].read().image
    assert top.shape == (96, 96, 3) and top.dtype == np.uint8 and top.std() > 5
    assert tactile.shape == (96, 96, 3)
    diff = np.abs(tactile.astype(int) - env.tactile_reference().astype(int)).mean(axis=2)
    assert (diff > 25).mean() > 0.02


def test_contact_extraction_finds_the_physical_contact(env):
    """Against the untouched-gel reference, the extractor finds the rendered contact within 0.5 mm of the truth."""
    from vitac.runtime.contact import ContactExtractor

    env.reset(0)
    truth = env.truth()
    contact = ContactExtractor(reference=env.tactile_reference()).extract(env.render_tactile())
    assert contact is not None
    err_m = np.linalg.norm(np.array([contact.u, contact.v]) - truth.contact_uv_px) / env.pad.p2m
    assert err_m < 0.5e-3
    assert abs(contact.angle_rad - truth.angle_rad) < 0.1


@pytest.mark.slow
def test_expert_traces_the_cable_through_the_controller(tmp_path):
    """The scripted expert runs a 3 s trace on the cable through the controller; the rod slides physically."""
    from vitac.runtime.control.factory import build_sim_controller
    from vitac.runtime.control import TraceParams

    controller = build_sim_controller("cable", policy="expert", image_size=96, sim_overrides={"engine": "mujoco"},
                                      episodes_dir=tmp_path, realtime=False)
    try:
        start_arc = controller.plant.truth().arc_length_m
        summary = controller.run_episode(TraceParams(max_duration_s=3.0), timeout=600)
        truth = controller.plant.truth()
    finally:
        controller.close()
    assert summary.steps > 0
    assert truth.collision is None
    # material was pulled through the fingers (the MuJoCo expert slides at 20-30 mm/s after a 1 s
    # ramp, and ExpertPolicy re-anchors at the lagging measured pose: ~7 mm in 3 s, seed 0)
    assert truth.arc_length_m > start_arc + 0.005


def test_chain_qpos_lays_the_capsule_chain_through_the_layout(env):
    """Reset places the rod's vertices on the seeded layout: each compiled segment is ds long and follows it."""
    from vitac.runtime.sim.mujoco.objects import chain_qpos

    pts = np.array([[0.0, 0.0, 0.1], [0.01, 0.0, 0.1], [0.02, 0.0, 0.09], [0.02, 0.01, 0.08], [0.01, 0.02, 0.08]])
    free, balls = chain_qpos(pts)
    assert free.shape == (7,) and balls.shape == (3, 4)
    np.testing.assert_allclose(free[:3], pts[0])
    np.testing.assert_allclose(np.linalg.norm(balls, axis=1), 1.0)
    # the chain these angles build, in numpy: each segment's direction equals the layout's
    rot, p, out = None, pts[0], [pts[0]]
    quats = [free[3:]] + list(balls)
    for q in quats:
        w, x, y, z = q
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        rot = r if rot is None else rot @ r
        seg = np.linalg.norm(pts[len(out)] - pts[len(out) - 1])
        p = p + seg * rot[:, 0]
        out.append(p)
    np.testing.assert_allclose(np.array(out), pts, atol=1e-9)
    # and in the compiled scene: consecutive rod bodies are ds apart, vertex 0 at the held end
    gaps = np.linalg.norm(np.diff(env.rod_points(), axis=0), axis=1)
    np.testing.assert_allclose(gaps, env.spec.spacing_m, rtol=1e-6)


def test_the_free_end_carries_its_tip_marker_seen_only_by_the_top_camera(env):
    """The rod's far end has a visual tip (the preset's tip colour): no contacts, no mass, in the group the pad hides."""
    from vitac.runtime.sim.mujoco.objects import ROD_NAME, TIP_RADIUS_M

    env.reset(0)
    m, d = env.model, env.data
    tip = m.geom(f"{ROD_NAME}_tip")
    assert int(tip.contype[0]) == 0 and int(tip.conaffinity[0]) == 0
    assert int(tip.group[0]) == 1                                      # the group tactile_depth() hides
    np.testing.assert_allclose(tip.size[0], TIP_RADIUS_M)
    np.testing.assert_allclose(tip.rgba[:3], np.array(env.preset.tip_colour_rgb) / 255.0, atol=1e-3)
    np.testing.assert_allclose(d.geom_xpos[tip.id], env.rod_points()[-1], atol=1e-9)
    rod_bodies = [m.body(f"{ROD_NAME}_{i}").id for i in range(env.spec.vertices)]
    np.testing.assert_allclose(sum(m.body_mass[b] for b in rod_bodies), env.spec.mass_kg, rtol=1e-9)
    shown = env.render_top(480, 480)
    rgba = m.geom_rgba[tip.id].copy()
    m.geom_rgba[tip.id, 3] = 0.0
    try:
        hidden = env.render_top(480, 480)
    finally:
        m.geom_rgba[tip.id] = rgba
    changed = np.abs(shown.astype(int) - hidden.astype(int)).max(axis=2) > 30
    # a 12 mm disc is ~8 px across at 480 px per 0.72 m: dozens of pixels, unless the arm hides it
    assert changed.sum() > 20


def test_pad_camera_pixels_are_the_tactile_pads(env):
    """A pixel's point seen by the pad camera is where TactilePad.pixel_to_pad puts it (the contact scale)."""
    env.reset(0)
    cam, pad = env.pad_camera(), env.pad
    assert cam.pixel_m == pytest.approx(1.0 / pad.p2m, rel=1e-9)
    uv = np.array([[5.0, 7.0], [90.0, 12.0], [47.5, 47.5], [20.0, 88.0]])
    on_pad = env._pad_to_world() @ np.c_[pad.pixel_to_pad(uv), np.ones(4)].T          # (4, 4) homogeneous
    seen = cam.to_camera(on_pad[:3].T)
    expect = cam.pixel_points(uv[:, 1], uv[:, 0], -seen[:, 2])
    np.testing.assert_allclose(seen[:, :2], expect[:, :2], atol=1e-6)


def test_contact_pixels_lie_on_the_rods_surface(env):
    """Every pressed pixel, back-projected with its depth, is one radius from the rod's centre line."""
    env.reset(0)
    depth = env.tactile_depth()
    cam = env.pad_camera(depth.shape)
    rows, cols = np.nonzero(depth < env.optics.gel_surface_distance_m)
    assert rows.size > 50
    pts = cam.pixel_points(rows.astype(float), cols.astype(float), depth[rows, cols])
    poly = cam.to_camera(env.rod_points())
    a, ab = poly[:-1], poly[1:] - poly[:-1]
    t = np.clip(np.einsum("nsk,sk->ns", pts[:, None] - a, ab) / np.einsum("sk,sk->s", ab, ab), 0, 1)
    dist = np.linalg.norm(pts[:, None] - (a + t[..., None] * ab), axis=2).min(axis=1)
    assert np.abs(dist - env.spec.radius_m).max() < 0.25e-3


def test_sliding_drags_the_gel_against_the_pads_motion(env):
    """Sliding the gripper toward the free end, friction pulls the pad back: the markers' shear points to p_0."""
    env.reset(0)
    direction = env.nominal_direction
    _move_right(env, 0.012 * direction, 0.02)
    force = env.pad_tangential_force()
    assert float(force @ direction) < -0.1
    cam = env.pad_camera()
    depth = env.tactile_depth()
    from vitac.runtime.sim.mujoco.tactile_surface import shear_field

    shear = shear_field((force @ cam.rotation)[:2], depth < env.optics.gel_surface_distance_m, cam.pixel_m,
                        env.optics.gel_thickness_m, env.engine.gel_shear_modulus_pa, env.engine.max_gel_shear_m)
    assert shear is not None
    k = np.unravel_index(np.argmax(np.linalg.norm(shear, axis=2)), shear.shape[:2])
    s_u, s_v = shear[k]
    moved = cam.rotation @ np.array([s_u, -s_v, 0.0]) * cam.pixel_m                  # back to the world [m]
    assert float(moved @ direction) < -0.5 * np.linalg.norm(moved)
    image = env.render_tactile()
    assert image.shape == (96, 96, 3) and image.dtype == np.uint8
