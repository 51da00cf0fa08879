"""Completion and centre-weight labels on synthetic episodes with known geometry (paper eqs. 4, 6-8)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter, write_labels
from vitac.runtime.errors import InputError
from vitac.runtime.labeller import (
    LabelError, completion_index, contact_to_world, episode_pad, episode_transform_pad_to_tcp, hold_no_contact,
    label_episode,
)
from vitac.runtime.tactile import TactilePad
from vitac.runtime.transforms import matrix_to_pose, pose_to_matrix, rotation_about_z

SIZE = 120                      # tactile image side [px]
PAD = TactilePad(width_m=0.03, height_m=0.03, image_width_px=SIZE, image_height_px=SIZE)   # p2m = 4000 px/m
P0 = np.array([0.40, 0.10, 0.20])  # holding (left) TCP [m]
#: Pad in TCP: u -> TCP y, v -> TCP z, normal -> TCP x (rotation [[0,0,1],[1,0,0],[0,1,0]]).
PAD_IN_TCP = [0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5]


def gel(rng: np.random.Generator, blob_uv=None) -> np.ndarray:
    """A flat-lit gel frame with noise and a bright elliptic imprint centred at ``blob_uv`` [px] (None = none)."""
    img = np.array([90.0, 81.0, 99.0], np.float32) + rng.normal(0, 2.0, (SIZE, SIZE, 3))
    if blob_uv is not None:
        mask = np.zeros((SIZE, SIZE), np.uint8)
        cv2.ellipse(mask, (int(blob_uv[0] * 16), int(blob_uv[1] * 16)), (14 * 16, 7 * 16), 10, 0, 360, 255, -1,
                    cv2.LINE_AA, shift=4)
        img += (mask.astype(np.float32) / 255.0 * 70)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def write_episode(path, uv_track, right_rotation=np.eye(3), right_positions=None, extra=None):
    """An episode whose right TCP moves along -y away from P0 with the given contact pixels (None = none)."""
    rng = np.random.default_rng(0)
    n = len(uv_track)
    if right_positions is None:
        right_positions = np.stack([P0 + [0.0, -0.05 - 0.25 * t / (n - 1), 0.0] for t in range(n)])
    left = np.concatenate([P0, [1, 0, 0, 0]])
    qr = matrix_to_pose(np.block([[right_rotation, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))[3:]
    meta = EpisodeMeta(sim=True, object="cable", object_kind="1d",
                       extra={"tactile_pad": PAD.model_dump(), "transform_pad_to_tcp": PAD_IN_TCP} | (extra or {}))
    with EpisodeWriter(path, meta, tactile="png", top="jpeg") as w:
        for t in range(n):
            ee = np.concatenate([left, right_positions[t], qr])
            g = np.array([0.0, 0.01])
            w.append(top=np.zeros((24, 32, 3), np.uint8), tactile=gel(rng, uv_track[t]), ee_pose=ee,
                     joint_positions=np.zeros(14), gripper=g, qpos=np.concatenate([ee, g]),
                     action=np.concatenate([ee, g]))
    return right_positions


UV = [None, None, (60, 60), (40, 70), (80, 50), None, None, (59.5, 59.5), (30, 40), (70, 75), None, None]


def test_completion_matches_known_geometry(tmp_path):
    """Identity-oriented sliding gripper: completion equals the hand-computed eq. 8 values, rules applied."""
    path = tmp_path / "ep.hdf5"
    right = write_episode(path, UV)
    with Episode.open(path) as ep:
        labels = label_episode(ep)
    # PAD_IN_TCP: u -> TCP y, v -> TCP z; TCP axes = world axes here; p2m = 4000 px/m
    c = (SIZE - 1) / 2
    world = {t: right[t] + [0.0, (uv[0] - c) / 4000, (uv[1] - c) / 4000] for t, uv in enumerate(UV) if uv}
    length = np.linalg.norm(world[9] - P0)
    expected = np.zeros(len(UV))
    last = 0.0
    for t in range(len(UV)):
        if t in world:
            last = min(np.linalg.norm(world[t] - P0) / length, 1.0)
        expected[t] = last
    np.testing.assert_allclose(labels.completion, expected, atol=2e-3)
    assert labels.completion[9] == pytest.approx(1.0)
    assert np.all(labels.completion[:2] == 0) and labels.completion[10] == labels.completion[11] == labels.completion[9]
    assert labels.completion[5] == labels.completion[6] == labels.completion[4]
    has = np.array([uv is not None for uv in UV])
    np.testing.assert_array_equal(labels.has_contact, has)
    np.testing.assert_allclose(labels.contact_uv[has], np.array([uv for uv in UV if uv]), atol=0.6)
    assert labels.info["final_frame"] == 9 and labels.info["first_contact_frame"] == 2
    np.testing.assert_allclose(labels.info["fixed_point_m"], P0)


def test_centre_weight_follows_eq4(tmp_path):
    """The centre weight is exp(-||p - c|| / ||c||) at contact frames and exp(-1) without contact."""
    path = tmp_path / "ep.hdf5"
    write_episode(path, UV)
    with Episode.open(path) as ep:
        labels = label_episode(ep)
    c = np.full(2, (SIZE - 1) / 2)
    for t, uv in enumerate(UV):
        if uv is None:
            assert labels.centre_weight[t] == pytest.approx(np.exp(-1))
        else:
            expected = np.exp(-np.linalg.norm(np.array(uv) - c) / np.linalg.norm(c))
            assert labels.centre_weight[t] == pytest.approx(expected, abs=0.01)
    assert labels.centre_weight[7] == pytest.approx(1.0, abs=0.01)


def test_rotated_gripper_centred_contact_gives_tcp_distance(tmp_path):
    """With the contact at the pad centre the world point is the TCP, whatever the gripper rotation."""
    path = tmp_path / "ep.hdf5"
    n = 6
    rot = rotation_about_z(0.7) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    right = np.stack([P0 + [0.1 * t / (n - 1) + 0.02, -0.03 - 0.2 * t / (n - 1), 0.01 * t] for t in range(n)])
    write_episode(path, [((SIZE - 1) / 2,) * 2] * n, right_rotation=rot, right_positions=right)
    with Episode.open(path) as ep:
        labels = label_episode(ep)
    d = np.linalg.norm(right - P0, axis=1)
    np.testing.assert_allclose(labels.completion, d / d[-1], atol=2e-3)
    np.testing.assert_allclose(labels.contact_world, right, atol=2e-4)


def test_pad_offset_from_meta_extra_is_used(tmp_path):
    """A transform_pad_to_tcp in meta extra moves every world contact by that offset."""
    path = tmp_path / "ep.hdf5"
    n = 4
    offset = [0.0, 0.0, 0.05, 1, 0, 0, 0]
    right = write_episode(path, [((SIZE - 1) / 2,) * 2] * n, extra={"transform_pad_to_tcp": offset})
    with Episode.open(path) as ep:
        assert np.allclose(episode_transform_pad_to_tcp(ep)[:3, 3], [0, 0, 0.05])
        labels = label_episode(ep)
    np.testing.assert_allclose(labels.contact_world, right + [0, 0, 0.05], atol=2e-4)


def test_default_pad_transform_is_the_kinematics_default(tmp_path):
    """Without a meta override the pad-in-TCP transform is KinematicsConfig's right-arm default."""
    from vitac.runtime.kinematics import KinematicsConfig

    path = tmp_path / "ep.hdf5"
    write_episode(path, [(60, 60)] * 2, extra={"transform_pad_to_tcp": None})
    with Episode.open(path) as ep:
        np.testing.assert_allclose(episode_transform_pad_to_tcp(ep),
                                   pose_to_matrix(np.array(KinematicsConfig().transform_pad_to_tcp["right"])))


def test_pad_geometry_from_meta_and_default(tmp_path):
    """The pad comes from meta extra when stored, else TactilePad defaults resized to the image."""
    path = tmp_path / "ep.hdf5"
    write_episode(path, [(60, 60)] * 2)
    with Episode.open(path) as ep:
        assert episode_pad(ep) == PAD
    path2 = tmp_path / "ep2.hdf5"
    write_episode(path2, [(60, 60)] * 2, extra={"tactile_pad": None})
    with Episode.open(path2) as ep:
        pad = episode_pad(ep)
        assert (pad.image_width_px, pad.width_m) == (SIZE, TactilePad().width_m)


def test_no_contact_anywhere_is_label_error(tmp_path):
    """An episode without a single contact raises LabelError naming the file."""
    path = tmp_path / "ep.hdf5"
    write_episode(path, [None] * 4)
    with Episode.open(path) as ep, pytest.raises(LabelError, match="no contact") as exc:
        label_episode(ep)
    assert exc.value.path == path


def test_completion_index_clips_and_keeps_nan():
    """completion_index divides by the last valid distance, clips to [0, 1], keeps NaN rows."""
    p0 = np.zeros(3)
    pts = np.array([[0.1, 0, 0], [np.nan] * 3, [0.3, 0, 0], [0.2, 0, 0]])
    out = completion_index(pts, p0)
    np.testing.assert_allclose(out[[0, 2, 3]], [0.5, 1.0, 1.0])
    assert np.isnan(out[1])
    with pytest.raises(InputError, match="p0"):
        completion_index(pts, np.zeros(2))
    with pytest.raises(InputError):
        completion_index(np.full((2, 3), np.nan), p0)
    with pytest.raises(InputError, match="1 mm|0.001"):
        completion_index(np.array([[1e-4, 0, 0]]), p0)


def test_hold_rule():
    """Leading NaNs become 0 and later NaNs hold the last valid completion."""
    out = hold_no_contact(np.array([np.nan, 0.2, np.nan, 0.5, np.nan, np.nan]))
    np.testing.assert_array_equal(out, [0, 0.2, 0.2, 0.5, 0.5, 0.5])


def test_contact_to_world_matches_pose_composition():
    """contact_to_world equals transform_tcp_to_world @ transform_pad_to_tcp @ pad point (eq. 7)."""
    rng = np.random.default_rng(3)
    q = rng.normal(size=4)
    ee = np.concatenate([P0, [1, 0, 0, 0], rng.normal(size=3), q / np.linalg.norm(q)])
    t_pad = pose_to_matrix(np.array([0.01, 0.0, 0.02, 0.5, 0.5, 0.5, 0.5]))
    uv = np.array([[10.0, 100.0], [np.nan, np.nan]])
    out = contact_to_world(uv, np.stack([ee, ee]), PAD, t_pad)
    p = pose_to_matrix(ee[7:]) @ t_pad @ np.append(PAD.pixel_to_pad(uv[0]), 1.0)
    np.testing.assert_allclose(out[0], p[:3])
    assert np.all(np.isnan(out[1]))


def test_labels_written_and_reread(tmp_path):
    """Labels from label_episode survive write_labels and come back from Episode.labels."""
    path = tmp_path / "ep.hdf5"
    write_episode(path, UV)
    with Episode.open(path) as ep:
        labels = label_episode(ep, extractor=ContactExtractor())
    write_labels(path, labels)
    with Episode.open(path) as ep:
        np.testing.assert_array_equal(ep.labels.completion, labels.completion)
        np.testing.assert_allclose(ep.labels.contact_world, labels.contact_world)
        assert ep.labels.info["final_frame"] == 9


def test_stored_tactile_reference_is_used_by_the_labeller(tmp_path):
    """An LED hot spot looks like a contact without a reference; the stored untouched-gel frame cancels it."""
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    spot = 90 * np.exp(-((xx - 95) ** 2 + (yy - 95) ** 2) / (2 * 16.0 ** 2))
    lit = (70 + 30 * xx / SIZE + spot)[..., None] * np.array([1.0, 0.8, 1.2], np.float32)

    def frame(uv):
        img = gel(rng, uv).astype(np.float32) - np.array([90.0, 81.0, 99.0], np.float32) + lit
        return np.clip(img, 0, 255).astype(np.uint8)

    path = tmp_path / "ep.hdf5"
    meta = EpisodeMeta(sim=True, object="cable", object_kind="1d",
                       extra={"tactile_pad": PAD.model_dump(), "transform_pad_to_tcp": PAD_IN_TCP})
    uv = [(30, 40), (45, 80), (90, 30)]
    with EpisodeWriter(path, meta) as w:
        w.set_tactile_reference(frame(None))
        for t in range(3):
            ee = np.concatenate([P0, [1, 0, 0, 0], P0 - [0, 0.05 + 0.05 * t, 0], [1, 0, 0, 0]])
            w.append(top=np.zeros((8, 8, 3), np.uint8), tactile=frame(uv[t]), ee_pose=ee, joint_positions=np.zeros(14),
                     gripper=np.zeros(2), qpos=np.r_[ee, 0, 0], action=np.r_[ee, 0, 0])
    with Episode.open(path) as ep:
        assert ep.tactile_reference.shape == (SIZE, SIZE, 3)
        labels = label_episode(ep)
    np.testing.assert_allclose(labels.contact_uv, np.array(uv, float), atol=0.6)


def test_mirrored_setup_slides_the_left_arm(tmp_path):
    """meta extra sliding_arm='left' takes the contact through the left TCP and p0 from the right TCP."""
    path = tmp_path / "ep.hdf5"
    n = 4
    right = write_episode(path, [((SIZE - 1) / 2,) * 2] * n, extra={"sliding_arm": "left"})
    with Episode.open(path) as ep:
        labels = label_episode(ep)
    # the left TCP sits still at P0: every contact is there, p0 is the (moving) right TCP at frame 0
    np.testing.assert_allclose(labels.contact_world, np.tile(P0, (n, 1)), atol=2e-4)
    np.testing.assert_allclose(labels.info["fixed_point_m"], right[0])
    assert labels.info["sliding_arm"] == "left"


def test_pad_of_wrong_resolution_is_refused(tmp_path):
    """An explicit pad whose image size differs from the stored tactile frames is an InputError naming pad."""
    path = tmp_path / "ep.hdf5"
    write_episode(path, [(60, 60)] * 2)
    with Episode.open(path) as ep, pytest.raises(InputError, match="pad"):
        label_episode(ep, pad=TactilePad())


def test_labels_match_simulator_ground_truth(tmp_path):
    """On a simulated pull, labelled contacts, world points and traced length agree with the simulator's truth."""
    from vitac.runtime.sim.env import SimEnvironment
    from vitac.runtime.sim.sim_config import SimConfig

    env = SimEnvironment("shoelace", seed=3, config=SimConfig(pad=TactilePad(image_width_px=160, image_height_px=160),
                                                                top_size_px=(96, 96)))
    kin, start, q = env.kinematics, env.start_tcp_poses(), env.robot.read_state().joint_positions
    meta = EpisodeMeta(sim=True, object="shoelace", object_kind="1d", extra={"tactile_pad": env.pad.model_dump()})
    path = tmp_path / "sim.hdf5"
    with EpisodeWriter(path, meta) as w:
        w.set_tactile_reference(env.tactile_reference())
        for t in range(20):
            target = start["right"].copy()
            target[:3, 3] += env.nominal_direction * 0.25 * t / 30.0   # pull at 0.25 m/s
            q = kin.solve_ik({"right": target}, q).q
            env.robot.command_joints(q)
            env.step_for(1 / 30)
            st = env.robot.read_state()
            ee = kin.ee_pose(st.joint_positions)
            w.append(top=env.world.render_top(), tactile=env.world.render_tactile(), ee_pose=ee,
                     joint_positions=st.joint_positions, gripper=st.gripper, qpos=np.r_[ee, st.gripper],
                     action=np.r_[ee, st.gripper], timestamp=env.time_s, sim=env.truth().to_dict())
    with Episode.open(path) as ep:
        labels, sim = label_episode(ep), ep.sim
    assert sim["holding"][-1] == 1.0 and labels.has_contact.all()
    np.testing.assert_allclose(labels.contact_uv, sim["contact_uv_px"], atol=0.5)
    np.testing.assert_allclose(labels.contact_world, sim["contact_world"], atol=5e-4)
    np.testing.assert_allclose(labels.info["fixed_point_m"], sim["p0"][0], atol=1e-4)
    assert abs(labels.info["traced_length_m"] - sim["arc_length_m"][-1]) < 2e-3  # taut, straight segment
