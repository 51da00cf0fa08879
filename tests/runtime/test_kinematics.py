"""YuMi kinematics: FK/IK round trips, limits, unreachable targets, joint-name mapping, the tracing corridor."""
from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError, InputError, KinematicsError
from vitac.runtime.kinematics import BUNDLED_URDF, KinematicsConfig, YumiKinematics
from vitac.runtime.spaces import ARM_JOINT_NAMES
from vitac.runtime.transforms import matrix_to_pose, rotation_angle_between


@pytest.fixture(scope="module")
def kin() -> YumiKinematics:
    return YumiKinematics()


def translation(p) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = p
    return t


def interior_sample(kin: YumiKinematics, rng: np.random.Generator, margin: float = 0.05) -> np.ndarray:
    return rng.uniform(kin.lower + margin, kin.upper - margin)


def fd_jacobian(kin: YumiKinematics, q: np.ndarray, arm: str, h: float = 1e-6) -> np.ndarray:
    """World-aligned TCP Jacobian by central differences of forward() (numpy only)."""
    sl = kin.arm_slice(arm)
    j = np.zeros((6, 7))
    for k in range(7):
        dq = np.zeros(14)
        dq[sl.start + k] = h
        tp, tm = kin.forward(q + dq)[arm], kin.forward(q - dq)[arm]
        j[:3, k] = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
        w = tp[:3, :3] @ tm[:3, :3].T                 # small rotation in world axes
        j[3:, k] = np.array([w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]]) / (2 * 2 * h)
    return j


def test_joint_names_limits_and_speeds_follow_the_reference(kin):
    """joint_names is ARM_JOINT_NAMES; limits and speeds are the reference figures, by name."""
    assert kin.joint_names == ARM_JOINT_NAMES
    i2, i4 = ARM_JOINT_NAMES.index("yumi_joint_2_r"), ARM_JOINT_NAMES.index("yumi_joint_4_l")
    assert kin.lower[i2] == pytest.approx(-2.50454747661) and kin.upper[i2] == pytest.approx(0.759218224618)
    assert kin.upper[i4] == pytest.approx(5.06145483078)
    np.testing.assert_allclose(kin.velocity_limit[[0, 1, 2, 3]], 3.14159265359)
    np.testing.assert_allclose(kin.velocity_limit[[11, 12, 13]], 6.98131700798)


def test_wrists_nearly_coincide_at_zero(kin):
    """At q = 0 both wrist flanges sit at about (0.565, 0, 0.518) m, as the reference says."""
    model = pin.buildModelFromUrdf(str(BUNDLED_URDF))
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    for name in ("yumi_link_7_l", "yumi_link_7_r"):
        np.testing.assert_allclose(data.oMf[model.getFrameId(name)].translation, [0.565, 0.0, 0.518], atol=3e-3)


def test_ready_posture_points_both_grippers_down(kin):
    """The ready posture puts the TCPs at the documented points, identity orientation, within limits."""
    q = kin.ready_posture()
    assert kin.within_limits(q)
    t = kin.forward(q)
    np.testing.assert_allclose(t["left"][:3, 3], [0.42, 0.10, 0.20], atol=1e-4)
    np.testing.assert_allclose(t["right"][:3, 3], [0.42, -0.05, 0.20], atol=1e-4)
    for arm in ("left", "right"):
        assert rotation_angle_between(t[arm][:3, :3], np.eye(3)) < 1e-3
        assert t[arm][:3, 2] @ [0, 0, 1] > 0.999          # TCP z points back up into the gripper
    assert np.min(np.minimum(q - kin.lower, kin.upper - q)) > 0.5


def test_ee_pose_is_the_spaces_layout_of_forward(kin):
    """ee_pose is (left pose, right pose) with qw >= 0, equal to forward() converted."""
    q = kin.ready_posture() + 0.1
    ee, t = kin.ee_pose(q), kin.forward(q)
    assert ee.shape == (14,)
    np.testing.assert_allclose(ee[:7], matrix_to_pose(t["left"]))
    np.testing.assert_allclose(ee[7:], matrix_to_pose(t["right"]))
    assert ee[3] >= 0 and ee[10] >= 0


def test_pad_frame_default_axes(kin):
    """At the ready posture the default pad has u along -y world, v down, the normal along +x world."""
    q = kin.ready_posture()
    for arm in ("left", "right"):
        pad = kin.transform_pad_to_world(q, arm)
        np.testing.assert_allclose(pad, kin.forward(q)[arm] @ kin.transform_pad_to_tcp(arm))
        np.testing.assert_allclose(pad[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-3)
        # gripper words: u along gripper base y, v along gripper base z (towards the opening)
        model = pin.buildModelFromUrdf(str(BUNDLED_URDF))
        data = model.createData()
        pin.framesForwardKinematics(model, data, q)
        base = data.oMf[model.getFrameId(f"gripper_{arm[0]}_base")].rotation
        np.testing.assert_allclose(pad[:3, 0], base[:, 1], atol=1e-9)
        np.testing.assert_allclose(pad[:3, 1], base[:, 2], atol=1e-9)
        np.testing.assert_allclose(pad[:3, 2], base[:, 0], atol=1e-9)


def test_jacobian_matches_finite_differences(kin):
    """jacobian() equals central differences of forward() (world-aligned at the TCP)."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = interior_sample(kin, rng)
        for arm in ("left", "right"):
            np.testing.assert_allclose(kin.jacobian(q, arm), fd_jacobian(kin, q, arm), atol=2e-6)


def test_ik_round_trip_on_random_reachable_poses(kin):
    """FK of random configurations, solved from a perturbed start, is reached within 0.1 mm and 0.1 deg."""
    rng = np.random.default_rng(0)
    for _ in range(60):
        q_true = interior_sample(kin, rng)
        targets = kin.forward(q_true)
        start = np.clip(q_true + rng.normal(0.0, 0.15, 14), kin.lower, kin.upper)
        res = kin.solve_ik(targets, start)
        assert res.success, res
        reached = kin.forward(res.q)
        for arm in ("left", "right"):
            assert np.linalg.norm(reached[arm][:3, 3] - targets[arm][:3, 3]) <= 1e-4
            assert np.degrees(rotation_angle_between(reached[arm][:3, :3], targets[arm][:3, :3])) <= 0.1
        assert res.position_error_m <= kin.config.position_tolerance_m
        assert res.rotation_error_rad <= kin.config.rotation_tolerance_rad
        assert kin.within_limits(res.q)


def test_ik_cold_start_from_ready_reaches_workspace_poses(kin):
    """Pointing-down poses in front of the robot are reached from the ready posture (no warm start)."""
    rng = np.random.default_rng(1)
    q0 = kin.ready_posture()
    for _ in range(20):
        for arm, y in (("left", rng.uniform(0.0, 0.2)), ("right", rng.uniform(-0.35, 0.0))):
            t = translation([rng.uniform(0.35, 0.5), y, rng.uniform(0.1, 0.3)])
            t[:3, :3] = pin.rpy.rpyToMatrix(*rng.uniform(-0.3, 0.3, 3))
            res = kin.solve_ik({arm: t}, q0)
            assert res.success, (arm, t[:3, 3], res)


def test_ik_respects_joint_limits_even_when_failing(kin):
    """Every IK result lies within the joint limits, including starts outside them and targets beyond them."""
    rng = np.random.default_rng(2)
    for _ in range(30):
        q_true = rng.uniform(kin.lower - 0.5, kin.upper + 0.5)        # partly outside the limits
        targets = kin.forward(q_true)
        start = rng.uniform(kin.lower - 0.3, kin.upper + 0.3)
        res = kin.solve_ik(targets, start)
        assert kin.within_limits(res.q)
        assert np.all(np.isfinite(res.q))


def test_unreachable_target_fails_cleanly(kin):
    """A target 2 m away returns success False with its residual and the failing arm, no exception."""
    q0 = kin.ready_posture()
    res = kin.solve_ik({"right": translation([2.0, -0.5, 0.5])}, q0)
    assert not res.success
    assert res.failed_arms == ("right",)
    assert res.position_error_m > 1.0
    assert res.iterations <= kin.config.max_iterations
    assert kin.within_limits(res.q)
    np.testing.assert_array_equal(res.q[:7], q0[:7])


def test_untargeted_arm_keeps_q_init(kin):
    """Arms not named in the targets keep q_init exactly."""
    q0 = kin.ready_posture()
    t = kin.forward(q0)["left"]
    t[:3, 3] += [0.0, 0.01, 0.0]
    res = kin.solve_ik({"left": t}, q0)
    assert res.success
    np.testing.assert_array_equal(res.q[7:], q0[7:])
    assert np.abs(res.q[:7] - q0[:7]).max() > 1e-4


def test_tracing_corridor_sweep_along_minus_y(kin):
    """Right TCP pointing down slides along -y by 0.45 m in 5 mm warm-started steps: all succeed, smoothly."""
    for x, z in ((0.40, 0.15), (0.45, 0.25), (0.42, 0.20)):
        q = kin.ready_posture()
        start = kin.forward(q)["right"][:3, 3]
        path = [start + (np.array([x, 0.05, z]) - start) * s for s in np.linspace(0, 1, 30)[1:]]
        path += [np.array([x, y, z]) for y in np.arange(0.05, -0.40 - 1e-9, -0.005)]
        left_hold = kin.forward(q)["left"]
        for p in path:
            res = kin.solve_ik({"left": left_hold, "right": translation(p)}, q)
            assert res.success, (x, z, p, res)
            assert kin.within_limits(res.q)
            assert np.abs(res.q - q).max() < 0.1          # no branch jump between neighbouring targets
            q = res.q


def test_solve_ik_ee_pose_matches_solve_ik(kin):
    """solve_ik_ee_pose takes the (14,) ee_pose layout and reaches it."""
    q = kin.ready_posture()
    target_q = q + 0.05
    res = kin.solve_ik_ee_pose(kin.ee_pose(target_q), q)
    assert res.success
    np.testing.assert_allclose(kin.ee_pose(res.q), kin.ee_pose(target_q), atol=2e-5)


def test_bad_inputs_raise_input_error(kin):
    """Non-finite or ill-shaped q, targets, unknown arms and non-rigid targets raise InputError."""
    q = kin.ready_posture()
    t = kin.forward(q)["left"]
    bad_q = q.copy()
    bad_q[3] = np.nan
    with pytest.raises(InputError, match="q"):
        kin.forward(bad_q)
    with pytest.raises(InputError):
        kin.forward(q[:7])
    with pytest.raises(InputError, match="q_init"):
        kin.solve_ik({"left": t}, bad_q)
    nan_t = t.copy()
    nan_t[0, 3] = np.inf
    with pytest.raises(InputError, match="left"):
        kin.solve_ik({"left": nan_t}, q)
    with pytest.raises(InputError, match="rigid"):
        kin.solve_ik({"left": t * np.diag([2.0, 1.0, 1.0, 1.0])}, q)
    with pytest.raises(InputError, match="middle"):
        kin.solve_ik({"middle": t}, q)
    with pytest.raises(InputError, match="arm"):
        kin.jacobian(q, "middle")


def test_joint_order_is_by_name_not_index(kin, tmp_path):
    """A URDF whose Pinocchio q starts with the right arm gives the same FK, Jacobians and limits."""
    # Pinocchio orders sibling joints by name: renaming right joint 1 puts the right arm first.
    path = tmp_path / "yumi_right_first.urdf"
    path.write_text(BUNDLED_URDF.read_text().replace('name="yumi_joint_1_r"', 'name="a_joint_1_r"'))
    assert pin.buildModelFromUrdf(str(path)).names[1] == "a_joint_1_r"
    other = YumiKinematics(KinematicsConfig(urdf=path, urdf_joint_names={"yumi_joint_1_r": "a_joint_1_r"}))
    assert other.urdf == path
    rng = np.random.default_rng(4)
    q = interior_sample(kin, rng)
    for arm in ("left", "right"):
        np.testing.assert_allclose(other.forward(q)[arm], kin.forward(q)[arm], atol=1e-12)
        np.testing.assert_allclose(other.jacobian(q, arm), kin.jacobian(q, arm), atol=1e-12)
    np.testing.assert_allclose(other.lower, kin.lower)
    start = np.clip(q + 0.05, kin.lower, kin.upper)
    res, ref = other.solve_ik(kin.forward(q), start), kin.solve_ik(kin.forward(q), start)
    assert res.success and ref.success
    np.testing.assert_allclose(res.q, ref.q, atol=1e-9)


def test_renamed_joints_map_through_config(kin, tmp_path):
    """A URDF naming the joints differently works through urdf_joint_names."""
    text = BUNDLED_URDF.read_text()
    mapping = {n: n.replace("yumi_joint_", "arm_j") for n in ARM_JOINT_NAMES}
    for ours, theirs in mapping.items():
        text = text.replace(f'name="{ours}"', f'name="{theirs}"')
    path = tmp_path / "renamed.urdf"
    path.write_text(text)
    other = YumiKinematics(KinematicsConfig(urdf=path, urdf_joint_names=mapping))
    q = kin.ready_posture()
    np.testing.assert_allclose(other.ee_pose(q), kin.ee_pose(q), atol=1e-12)


def test_missing_joint_or_frame_raises_kinematics_error(tmp_path):
    """A URDF without an arm joint, or without the TCP frame, raises KinematicsError naming it."""
    text = BUNDLED_URDF.read_text()
    path = tmp_path / "no_j5.urdf"
    path.write_text(re.sub(r'name="yumi_joint_5_l"', 'name="something_else"', text))
    with pytest.raises(KinematicsError, match="yumi_joint_5_l"):
        YumiKinematics(KinematicsConfig(urdf=path))
    with pytest.raises(KinematicsError, match="no_such_tcp"):
        YumiKinematics(KinematicsConfig(tcp_frames={"left": "no_such_tcp", "right": "yumi_tcp_r"}))
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'/>")
    with pytest.raises(KinematicsError, match="broken.urdf"):
        YumiKinematics(KinematicsConfig(urdf=broken))


def test_other_tcp_frame_through_config(kin):
    """tcp_frames may name another frame: gripper_*_base sits 0.13 m behind the TCP."""
    other = YumiKinematics(KinematicsConfig(tcp_frames={"left": "gripper_l_base", "right": "gripper_r_base"}))
    q = kin.ready_posture()
    for arm in ("left", "right"):
        tcp = kin.forward(q)[arm]
        offset = other.forward(q)[arm][:3, 3] - tcp[:3, 3]
        np.testing.assert_allclose(offset, 0.13 * tcp[:3, 2], atol=1e-12)


def test_config_validation_names_the_field(tmp_path):
    """Bad config values raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match="tcp_frames"):
        build_config(KinematicsConfig, {"tcp_frames": {"left": "yumi_tcp_l"}})
    with pytest.raises(ConfigError, match="transform_pad_to_tcp"):
        build_config(KinematicsConfig, {"transform_pad_to_tcp": {"left": [0, 0, 0, 2, 0, 0, 0],
                                                                 "right": [0, 0, 0, 1, 0, 0, 0]}})
    with pytest.raises(ConfigError, match="ready_posture"):
        build_config(KinematicsConfig, {"ready_posture": [0.0] * 13})
    with pytest.raises(ConfigError, match="urdf_joint_names"):
        build_config(KinematicsConfig, {"urdf_joint_names": {"yumi_joint_8_l": "x"}})
    with pytest.raises(ConfigError, match="does not exist"):
        build_config(KinematicsConfig, {"urdf": str(tmp_path / "missing.urdf")})
    with pytest.raises(ConfigError, match="max_iterations"):
        build_config(KinematicsConfig, {"max_iterations": 0})


def test_long_tracing_motion_does_not_drift_to_the_limits(kin):
    """1500 warm-started tracing steps back and forth all succeed and stay clear of the joint limits."""
    from vitac.runtime.benches.ik import tracing_trajectory

    q = kin.ready_posture()
    worst = np.inf
    for t in tracing_trajectory(kin, 1500, seed=3):
        res = kin.solve_ik(t, q)
        assert res.success, res
        q = res.q
        worst = min(worst, float(np.min(np.minimum(q - kin.lower, kin.upper - q))))
    assert worst > 0.2


def test_bench_ik_report_shape():
    """`vitac bench ik` returns the documented figures and the pink+daqp baseline (no timing asserted)."""
    from vitac.runtime.bench import BenchOptions
    from vitac.runtime.benches.ik import run

    doc = run(BenchOptions(repeats=20)).to_dict()
    names = {r["name"]: r for r in doc["results"]}
    assert {"dual_arm_warm_solve", "dual_arm_cold_solve", "warm_vs_pink_daqp"} <= set(names)
    assert names["warm_vs_pink_daqp"]["unit"] == "x"
    assert names["dual_arm_warm_success"]["median"] == 100.0
    sources = {b["name"]: b["source"] for b in doc["baselines"]}
    assert sources["pink_daqp_dual_arm_solve"] == "issue 2 (measured on this machine)"
    assert sources["pinocchio_example_dual_arm_warm_solve"] == "measured in this run"


def test_restarts_recover_cold_failures(kin):
    """With restarts, targets that a far cold start misses are reached (seeded, so repeatable)."""
    rng = np.random.default_rng(6)
    with_restarts = YumiKinematics(KinematicsConfig(restarts=8))
    missed = 0
    for _ in range(15):
        targets = {"left": kin.forward(interior_sample(kin, rng))["left"]}
        start = interior_sample(kin, rng)
        if not kin.solve_ik(targets, start).success:
            missed += 1
            res = with_restarts.solve_ik(targets, start)
            assert res.success, res
            np.testing.assert_array_equal(res.q, with_restarts.solve_ik(targets, start).q)
    assert missed > 0                                       # the property was exercised


def test_tcp_frame_of_the_other_arm_is_refused():
    """A TCP frame not moved by all seven joints of its arm raises KinematicsError."""
    with pytest.raises(KinematicsError, match="yumi_tcp_r"):
        YumiKinematics(KinematicsConfig(tcp_frames={"left": "yumi_tcp_r", "right": "yumi_tcp_r"}))


def test_shared_instance_is_thread_safe(kin):
    """Threads sharing one instance get the same FK and IK answers as sequential calls."""
    import threading

    rng = np.random.default_rng(7)
    qs = [interior_sample(kin, rng) for _ in range(40)]
    fk_ref = [kin.forward(q) for q in qs]
    ik_ref = [kin.solve_ik(fk_ref[i], qs[i] + 0.02).q for i in range(len(qs))]
    errors = []

    def fk_worker():
        for _ in range(20):
            for q, ref in zip(qs, fk_ref):
                if not np.allclose(kin.forward(q)["right"], ref["right"], atol=1e-12):
                    errors.append("fk")

    def ik_worker():
        for _ in range(5):
            for i, q in enumerate(qs):
                if not np.allclose(kin.solve_ik(fk_ref[i], q + 0.02).q, ik_ref[i], atol=1e-12):
                    errors.append("ik")

    import sys

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)                           # switch threads often, so races would show
    try:
        threads = [threading.Thread(target=fk_worker), threading.Thread(target=ik_worker)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
    finally:
        sys.setswitchinterval(interval)
    assert not errors


#: The reference figures (shared/reference/yumi-kinematics.md), typed in independently of the URDF.
REFERENCE_CHAIN = {  # joint: (xyz, rpy, lower, upper, velocity)
    "2": ((0.03, 0, 0.1), (np.pi / 2, 0, 0), -2.50454747661, 0.759218224618, 3.14159265359),
    "7": ((-0.03, 0.17283, 0), (-np.pi / 2, 0, 0), -2.94087978961, 2.94087978961, 3.14159265359),
    "3": ((-0.04188, 0, 0.07873), (np.pi / 2, -np.pi / 2, 0), -2.15548162621, 1.3962634016, 3.14159265359),
    "4": ((0.0405, 0.16461, 0), (-np.pi / 2, 0, 0), -5.06145483078, 5.06145483078, 6.98131700798),
    "5": ((-0.027, 0, 0.10039), (np.pi / 2, 0, 0), -1.53588974176, 2.40855436775, 6.98131700798),
    "6": ((0.027, 0.029, 0), (-np.pi / 2, 0, 0), -3.99680398707, 3.99680398707, 6.98131700798),
}
REFERENCE_JOINT_1 = {
    "r": ((0.05355, -0.0725, 0.41492), (-0.9795, -0.5682, -2.3155)),
    "l": ((0.05355, 0.0725, 0.41492), (0.9781, -0.5716, 2.3180)),
}


def test_urdf_matches_the_reference_figures():
    """Every arm joint's origin, axis, limits and speed in the URDF equal the reference table."""
    import xml.etree.ElementTree as ET

    root = ET.parse(BUNDLED_URDF).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}

    def floats(text):
        return [float(v) for v in text.split()]

    for side in ("l", "r"):
        table = {"1": (*REFERENCE_JOINT_1[side], -2.94087978961, 2.94087978961, 3.14159265359), **REFERENCE_CHAIN}
        for num, (xyz, rpy, lower, upper, velocity) in table.items():
            j = joints[f"yumi_joint_{num}_{side}"]
            assert j.get("type") == "revolute"
            np.testing.assert_allclose(floats(j.find("origin").get("xyz")), xyz, atol=1e-12)
            np.testing.assert_allclose(floats(j.find("origin").get("rpy")), rpy, atol=1e-12)
            assert floats(j.find("axis").get("xyz")) == [0, 0, 1]
            limit = j.find("limit")
            assert float(limit.get("lower")) == lower and float(limit.get("upper")) == upper
            assert float(limit.get("velocity")) == velocity
        chain = [joints[f"yumi_joint_{n}_{side}"] for n in ("1", "2", "7", "3", "4", "5", "6")]
        chain += [joints[f"yumi_link_7_{side}_joint"], joints[f"yumi_tcp_{side}_joint"]]
        assert chain[0].find("parent").get("link") == "yumi_body"
        for a, b in zip(chain, chain[1:]):                     # physical order 1, 2, 7, 3, 4, 5, 6, flange, TCP
            assert a.find("child").get("link") == b.find("parent").get("link")
        flange = joints[f"yumi_link_7_{side}_joint"].find("origin")
        np.testing.assert_allclose(floats(flange.get("xyz")), [0, 0, 0.007])
        np.testing.assert_allclose(floats(flange.get("rpy")), [0, 0, np.pi])
        tcp = joints[f"yumi_tcp_{side}_joint"].find("origin")
        np.testing.assert_allclose(floats(tcp.get("xyz")), [0, 0, 0.13])
    np.testing.assert_allclose(floats(joints["yumi_base_link_joint"].find("origin").get("xyz")), [0, 0, 0.1])


def test_limit_margin_is_kept_by_ik(kin):
    """With limit_margin_rad, IK results stay that far inside the URDF limits, which lower/upper still report."""
    margin = 0.05
    inner = YumiKinematics(KinematicsConfig(limit_margin_rad=margin))
    np.testing.assert_array_equal(inner.lower, kin.lower)
    rng = np.random.default_rng(8)
    for _ in range(20):
        targets = kin.forward(rng.uniform(kin.lower, kin.upper))          # some need joints near a limit
        res = inner.solve_ik(targets, rng.uniform(kin.lower, kin.upper))
        assert np.all(res.q >= kin.lower + margin - 1e-12) and np.all(res.q <= kin.upper - margin + 1e-12)


def test_static_target_does_not_creep(kin):
    """Solving for the pose the arm is already at returns q_init unchanged in 0 iterations (no posture creep)."""
    rng = np.random.default_rng(9)
    q = interior_sample(kin, rng)
    res = kin.solve_ik(kin.forward(q), q)
    assert res.success and res.iterations == 0
    np.testing.assert_array_equal(res.q, q)


def test_arm_chain_solver_directly(kin):
    """solve_arm_ik reaches a nearby target in reduced-q order, within the chain's limits."""
    from vitac.runtime.kinematics.arm_ik import solve_arm_ik

    chain = kin.arm_chain("right")
    q = kin.ready_posture()
    target = kin.forward(q + 0.03)["right"]
    sol = solve_arm_ik(chain, pin.SE3(target[:3, :3], target[:3, 3]), q[chain.index], kin.config)
    assert sol.success and sol.position_error_m <= kin.config.position_tolerance_m
    assert np.all(sol.q >= chain.lower) and np.all(sol.q <= chain.upper)
