"""Capsule collision model: exact segment distances, clear ready and tracing-start postures, named collisions."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.kinematics.collision import ARM_CAPSULES, DEFAULT_PAIRS, TABLE, Capsule, CollisionModel, segment_distances

MARGIN_M = 0.005  # ControllerConfig.collision_margin_m's default

#: Forearms crossed in front of the body (found by seeded sampling, rounded to mrad).
FOREARMS_CROSSED = np.array([2.359, -0.563, -0.816, -1.6, 3.153, 0.157, 0.24,
                             0.045, 0.297, 1.288, -0.049, 4.591, 1.479, -1.323])


@pytest.fixture(scope="module")
def kin():
    return YumiKinematics()


@pytest.fixture(scope="module")
def model(kin):
    return CollisionModel(kin)


def _brute_force(p1, q1, p2, q2, n=20001):
    """Smallest distance over ``n`` points of segment 1, each to its exact closest point of segment 2."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    x = p1 + s * (q1 - p1)                                        # (n, 3)
    d2 = q2 - p2
    t = np.clip((x - p2) @ d2 / (d2 @ d2), 0.0, 1.0)[:, None]
    return float(np.min(np.linalg.norm(x - (p2 + t * d2), axis=1)))


def test_segment_distance_is_exact_for_random_parallel_and_crossing_segments():
    """Matches a dense brute force (never above it) for random, parallel, collinear and crossing segments."""
    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = (rng.normal(size=(3, 60)) for _ in range(4))
    q2[:, :10] = p2[:, :10] + (q1 - p1)[:, :10] * rng.uniform(-2, 2, 10)        # parallel
    p2[:, 10:15] = p1[:, 10:15] + (q1 - p1)[:, 10:15] * 1.5                      # collinear, disjoint
    q2[:, 10:15] = p1[:, 10:15] + (q1 - p1)[:, 10:15] * 2.5
    d = segment_distances(p1, q1, p2, q2)
    bf = np.array([_brute_force(p1[:, k], q1[:, k], p2[:, k], q2[:, k]) for k in range(60)])
    assert np.all(d <= bf + 1e-12)
    np.testing.assert_allclose(d, bf, atol=2e-4)
    np.testing.assert_allclose(d[10:15], 0.5 * np.linalg.norm(q1 - p1, axis=0)[10:15], rtol=1e-9)
    cross = segment_distances(np.array([[-1.0], [0], [0]]), np.array([[1.0], [0], [0]]),
                              np.array([[0.0], [-1], [0.3]]), np.array([[0.0], [1], [0.3]]))
    np.testing.assert_allclose(cross, [0.3], atol=1e-12)


def test_ready_posture_and_simulated_tracing_starts_are_clear_by_the_margin(kin, model):
    """READY_POSTURE and the simulator's start grasps (several objects and seeds) keep every pair > margin."""
    from vitac.runtime.sim.env import SimEnvironment

    r = model.check(kin.ready_posture())
    assert r.distance_m > MARGIN_M, r
    for obj, seed in (("towel", 0), ("cable", 1), ("shoelace", 2)):
        env = SimEnvironment(obj, seed=seed, kinematics=kin)
        r = model.check(env.q_start)
        assert r.distance_m > MARGIN_M, (obj, seed, r)


def test_crossed_forearms_are_caught_and_named(model):
    """Forearms crossed in front of the body: negative clearance between a left and a right arm link."""
    r = model.check(FOREARMS_CROSSED)
    assert r.distance_m < -0.005
    assert r.pair[0].startswith("left_link_") and r.pair[1].startswith("right_link_"), r.pair
    assert {r.pair[0][5:], r.pair[1][6:]} <= {"link_3", "link_4", "link_5"}


def test_an_arm_into_the_table_and_into_the_body_are_caught(kin, model):
    """Right fingers driven below the table by IK, left wrist turned into the torso: the pair names them."""
    q0 = kin.ready_posture()
    target = kin.forward(q0)["right"].copy()
    target[2, 3] = 0.005                                          # TCP 5 mm above the table: fingertips in it
    ik = kin.solve_ik({"right": target}, q0)
    assert ik.success
    r = model.check(ik.q)
    assert r.pair == ("right_fingers", TABLE) and r.distance_m < 0, r
    q = q0.copy()
    q[2] = 2.3                                                    # left joint 7 (upper-arm roll) swings the wrist in
    r = model.check(q)
    assert r.pair[1] == "body" and r.pair[0].startswith("left_") and r.distance_m < 0, r


def test_table_height_and_pairs_are_configurable(kin, model):
    """Raising the table lowers every table clearance by as much; an unknown capsule name is refused."""
    q = kin.ready_posture()
    high = CollisionModel(kin, table_z_m=0.1)
    k = [i for i, p in enumerate(DEFAULT_PAIRS) if TABLE in p]
    np.testing.assert_allclose(high.clearances(q)[k], model.clearances(q)[k] - 0.1, atol=1e-12)
    with pytest.raises(InputError, match="pairs"):
        CollisionModel(kin, pairs=(("left_link_4", "right_elbow"),))
    with pytest.raises(InputError):
        Capsule("dot", "world", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.01)


def test_coal_and_numpy_backends_agree_on_random_configurations(kin):
    """Pinocchio/coal's computeDistances and the numpy capsules give the same smallest clearance (to 1e-9 m)."""
    pytest.importorskip("coal")
    fast, ref = CollisionModel(kin, backend="coal"), CollisionModel(kin, backend="numpy")
    assert fast.backend == "coal" and ref.backend == "numpy"
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = rng.uniform(kin.lower, kin.upper)
        a, b = fast.check(q), ref.check(q)
        assert abs(a.distance_m - b.distance_m) < 1e-9, (a, b)
        d = ref.clearances(q)
        assert abs(d[ref.pairs.index(a.pair)] - a.distance_m) < 1e-9      # the pair named has that clearance


def test_finger_capsule_ends_at_the_fingertips_not_beyond(kin, model):
    """The ``fingers`` capsule's segment ends at the TCP and its round end reaches the simulator's
    fingertips (``fingertip_length_m`` past the TCP), so a gripper held straight down with the TCP
    ``h`` above the table is ``h - fingertip_length_m`` clear of it."""
    from vitac.runtime.sim.sim_config import SimConfig

    tip = SimConfig().fingertip_length_m
    q = kin.ready_posture()
    seg = model.segments(q)
    tcp = kin.forward(q)
    for arm in ("left", "right"):
        k = model.names.index(f"{arm}_fingers")
        np.testing.assert_allclose(seg[:, k, 1], tcp[arm][:3, 3], atol=1e-9)
    (cap,) = [c for c in ARM_CAPSULES if c.name == "fingers"]
    assert cap.radius_m == pytest.approx(tip)
    down = tcp["right"].copy()
    down[:3, :3] = np.eye(3)                                      # TCP z up: the fingers point down
    down[2, 3] = 0.03
    ik = kin.solve_ik({"right": down}, q)
    assert ik.success
    k = DEFAULT_PAIRS.index(("right_fingers", TABLE))
    assert model.clearances(ik.q)[k] == pytest.approx(0.03 - tip, abs=1e-4)
