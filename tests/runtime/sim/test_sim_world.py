"""Tracing-world mechanics: slide, slack, across, rotation, drift, drop, over-trace, collisions, determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.sim.world import TracingWorld

DT = 0.004


def _pad_axes(world: TracingWorld, tcp: np.ndarray) -> np.ndarray:
    return (tcp @ world.transform_pad_to_tcp)[:3, :3]


def _move(world: TracingWorld, tcp: dict, delta: np.ndarray, steps: int = 50, openings=None) -> None:
    """Move the right TCP by ``delta`` [m] over ``steps`` servo steps."""
    g = np.full(2, world.preset.thickness_m) if openings is None else np.asarray(openings, float)
    for _ in range(steps):
        tcp["right"][:3, 3] += np.asarray(delta) / steps
        world.step(DT, tcp, g)


def _world(name: str = "shoelace", seed: int = 0, **cfg) -> tuple[TracingWorld, dict]:
    w = TracingWorld(name, SimConfig(**cfg), seed)
    return w, w.start_tcp_poses()


def test_start_grasp_is_centred_and_taut():
    """At the start the contact is present near the pad centre, taut, at the start arc length."""
    w, _ = _world()
    t = w.truth()
    assert t.contact_present and t.holding and t.taut and t.collision is None
    assert abs(t.arc_length_m - w.config.start_arc_length_m) < 1e-3
    assert abs(t.offset_m) <= w.config.start_offset_max_m + 1e-9
    assert np.allclose(t.contact_uv_px, w.pad.pad_to_pixel(np.r_[t.contact_pad_m, 0.0]))


def test_moving_away_slides_the_object_and_moving_back_slackens_it():
    """Arc length grows by the displacement along the object; moving back keeps it and goes slack."""
    w, tcp = _world("cable", 1)
    s0 = w.truth().arc_length_m
    _move(w, tcp, 0.10 * w.layout.direction)
    t1 = w.truth()
    assert t1.arc_length_m == pytest.approx(s0 + 0.10, abs=2e-3) and t1.taut
    _move(w, tcp, -0.03 * w.layout.direction)
    t2 = w.truth()
    assert not t2.taut and t2.holding
    assert t2.remaining_m == pytest.approx(t1.remaining_m, abs=1e-9)


def test_motion_across_shifts_the_object_in_the_finger():
    """Moving the gripper by d along the pad's v shifts the imprint offset by -d (it stays on its line)."""
    w, tcp = _world("shoelace", 2)
    e_v = _pad_axes(w, tcp["right"])[:, 1]
    before = w.truth()
    _move(w, tcp, 0.004 * e_v)
    after = w.truth()
    assert after.offset_m - before.offset_m == pytest.approx(-0.004, abs=2e-4)
    assert after.contact_uv_px[1] - before.contact_uv_px[1] == pytest.approx(-0.004 * w.pad.p2m, abs=5.0)


def test_rotation_about_the_pad_normal_turns_the_imprint():
    """Turning the right gripper by a about the pad normal changes the imprint angle by -a."""
    w, tcp = _world("rope", 3)
    a0 = w.truth().angle_rad
    axes = _pad_axes(w, tcp["right"])
    n = axes[:, 2]
    a = math.radians(8.0)
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    rot = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k
    tcp["right"][:3, :3] = rot @ tcp["right"][:3, :3]
    w.step(DT, tcp, np.full(2, w.preset.thickness_m))
    assert w.truth().angle_rad - a0 == pytest.approx(-a, abs=1e-3)


def test_hems_drift_toward_the_opening_heavier_faster_and_1d_objects_do_not():
    """Over the same straight motion, drift is towel > cloth > 0 and zero for a cable."""
    drift = {}
    for name in ("towel", "cloth", "cable"):
        w, tcp = _world(name, 4, pitch_deviation_max_rad=0.0)
        _move(w, tcp, 0.08 * w.layout.direction, steps=200)
        t = w.truth()
        assert t.holding
        drift[name] = t.drift_m
    assert drift["towel"] > drift["cloth"] > 0.0 and drift["cable"] == 0.0


def test_leaving_the_sensing_region_is_a_drop_with_no_contact():
    """Moving across by more than the half-height drops the object; no contact is rendered."""
    w, tcp = _world("cable", 5)
    e_v = _pad_axes(w, tcp["right"])[:, 1]
    _move(w, tcp, 0.016 * e_v, steps=80)
    t = w.truth()
    assert t.dropped and not t.holding and not t.over_traced and not t.contact_present
    assert np.all(np.isnan(t.contact_uv_px)) and "sensing region" in t.event


def test_opening_the_gripper_drops_the_object():
    """An opening wider than thickness + clearance drops it."""
    w, tcp = _world("towel", 6)
    _move(w, tcp, 0.01 * w.layout.direction, steps=5, openings=[w.preset.thickness_m, 0.02])
    assert w.truth().dropped and not w.truth().holding


def test_moving_past_the_end_over_traces():
    """Sliding beyond L loses the object at the end: over_traced, completion near 1."""
    w, tcp = _world("cloth", 7)
    last = None
    for _ in range(60):
        _move(w, tcp, 0.01 * w.layout.direction, steps=10)
        if w.truth().holding:
            last = w.truth()
        else:
            break
    t = w.truth()
    assert t.over_traced and not t.dropped and not t.holding
    assert last is not None and last.completion_true > 0.95


@pytest.mark.parametrize("case", ["gripper_gripper", "table_right", "joint_limit"])
def test_collisions_are_reported(case):
    """Grippers too close, fingertips below the table, and reported joint limits are collisions."""
    w, tcp = _world("shoelace", 8)
    if case == "gripper_gripper":
        _move(w, tcp, tcp["left"][:3, 3] - tcp["right"][:3, 3], steps=40)
    elif case == "table_right":
        _move(w, tcp, np.array([0.0, 0.0, -tcp["right"][2, 3]]), steps=60)
    else:
        w.report_collision("joint_limit", "yumi_joint_2_r at 0.9 rad")
    assert w.truth().collision == case


def test_same_seed_same_truth_and_images_other_seed_differs():
    """Two worlds with one seed and the same motion give identical truth and images."""
    runs = []
    for seed in (11, 11, 12):
        w, tcp = _world("napkin", seed)
        _move(w, tcp, 0.05 * np.array([0.0, -1.0, 0.0]), steps=30)
        runs.append((w.truth(), w.render_top(), w.render_tactile()))
    (ta, topa, taca), (tb, topb, tacb), (tc, topc, _) = runs
    assert ta.arc_length_m == tb.arc_length_m and np.array_equal(ta.contact_uv_px, tb.contact_uv_px)
    assert np.array_equal(topa, topb) and np.array_equal(taca, tacb)
    assert ta.p0.tolist() != tc.p0.tolist() and not np.array_equal(topa, topc)


def test_renders_have_the_configured_sizes():
    """Top renders come at any size; the tactile image at the pad's image size."""
    cfg = SimConfig(pad=SimConfig().pad.resized(96, 96), top_size_px=(320, 240))
    w = TracingWorld("towel", cfg, 0)
    assert w.render_top().shape == (240, 320, 3) and w.render_top(64, 48).shape == (48, 64, 3)
    tac = w.render_tactile()
    assert tac.shape == (96, 96, 3) and tac.dtype == np.uint8


def test_bad_step_inputs_raise_input_errors():
    """A non-positive dt, a missing arm or a wrong-shaped opening vector is an InputError naming it."""
    w, tcp = _world()
    g = np.zeros(2)
    with pytest.raises(InputError, match="dt"):
        w.step(0.0, tcp, g)
    with pytest.raises(InputError, match="transform_tcp_to_world"):
        w.step(DT, {"right": tcp["right"]}, g)
    with pytest.raises(InputError, match="gripper_openings"):
        w.step(DT, tcp, np.zeros(3))


def test_truth_contact_agrees_with_the_papers_completion_geometry():
    """||contact_world - p0|| equals the truth arc length within 1 % (the taut-segment assumption)."""
    w, tcp = _world("shoelace", 13)
    for _ in range(6):
        _move(w, tcp, 0.05 * np.array([0.0, -1.0, 0.0]) + 0.05 * np.array([0.0, 0.0, w.layout.direction[2]]))
        t = w.truth()
        assert t.holding and t.contact_present
        assert np.linalg.norm(t.contact_world - t.p0) == pytest.approx(t.arc_length_m, rel=0.01)
    d = t.to_dict()
    assert d["holding"] == 1.0 and d["collision"] == 0.0 and d["contact_world"].shape == (3,)


def test_snags_shift_the_object_suddenly_where_seeded():
    """Sliding past a seeded snag shifts the offset by its amount; none between snags (1D, no pitch)."""
    w, tcp = _world("rope", 14, pitch_deviation_max_rad=0.0, snag_rate_per_m=100.0)
    assert len(w.snag_arcs_m) > 3
    o0, s0 = w.truth().offset_m, w.truth().arc_length_m
    _move(w, tcp, 0.2 * w.layout.direction, steps=200)
    t = w.truth()
    crossed = w.snag_arcs_m <= s0 + 0.2 + 1e-3
    assert t.snag_m == pytest.approx(float(w.snag_shifts_m[crossed].sum()), abs=1e-12)
    if t.holding:
        assert t.offset_m - o0 == pytest.approx(t.snag_m, abs=2e-4)
