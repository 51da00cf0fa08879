"""Yoshikawa manipulability (paper eq. 1) and the w < lambda_w * w_max alert."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError, InputError
from vitac.runtime.kinematics import YumiKinematics

from test_kinematics import fd_jacobian  # the one finite-difference Jacobian of the tests
from vitac.runtime.kinematics.manipulability import (
    ManipulabilityConfig,
    ManipulabilityMonitor,
    sample_max_manipulability,
    yoshikawa_manipulability,
)


@pytest.fixture(scope="module")
def kin() -> YumiKinematics:
    return YumiKinematics()


def numpy_manipulability(kin: YumiKinematics, q: np.ndarray, arm: str, h: float = 1e-6) -> float:
    """sqrt(det(J J^T)) with J by central differences of forward(), numpy only."""
    j = fd_jacobian(kin, q, arm, h)
    return float(np.sqrt(max(np.linalg.det(j @ j.T), 0.0)))


def test_matches_numpy_reference(kin):
    """manipulability() equals sqrt(det(J J^T)) of a finite-difference Jacobian at random configurations."""
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(kin.lower, kin.upper)
        for arm in ("left", "right"):
            assert kin.manipulability(q, arm) == pytest.approx(numpy_manipulability(kin, q, arm), rel=1e-5, abs=1e-9)


def test_independent_of_jacobian_frame(kin):
    """w is the same with the TCP-local Jacobian as with the world-aligned one."""
    rng = np.random.default_rng(1)
    q = rng.uniform(kin.lower, kin.upper)
    arm_model = kin.arm_chain("left")
    j_local = pin.computeFrameJacobian(arm_model.model, arm_model.data, q[arm_model.index], arm_model.frame_id,
                                       pin.LOCAL)
    assert yoshikawa_manipulability(j_local) == pytest.approx(kin.manipulability(q, "left"), rel=1e-9)


def test_zero_at_the_q0_singularity(kin):
    """At q = 0 the Jacobian loses rank and w is ~0; it tends to 0 continuously towards q = 0."""
    q0 = np.zeros(14)
    monitor = kin.manipulability_monitor()
    for arm in ("left", "right"):
        assert np.linalg.svd(kin.jacobian(q0, arm), compute_uv=False)[-1] < 1e-8
        assert kin.manipulability(q0, arm) < 1e-8
        ws = [kin.manipulability(s * kin.ready_posture(), arm) for s in (0.1, 0.01, 0.001)]
        assert ws[0] > ws[1] > ws[2] and ws[2] < 0.01 * monitor.w_max[arm]
    assert monitor.update(q0).alert == {"left": True, "right": True}


def test_ready_posture_is_well_conditioned(kin):
    """The ready posture is far above the alert threshold (w > 0.5 w_max) for both arms."""
    reading = kin.manipulability_monitor().update(kin.ready_posture())
    assert not reading.any_alert
    assert min(reading.ratio.values()) > 0.5


def test_sampled_w_max_bounds_random_configurations(kin):
    """The sampled w_max is deterministic per seed and above w of fresh random configurations."""
    a = sample_max_manipulability(kin, "left", 300, seed=5, refine_steps=200)
    assert a == sample_max_manipulability(kin, "left", 300, seed=5, refine_steps=200)
    w_max = kin.manipulability_monitor().w_max
    rng = np.random.default_rng(11)
    for _ in range(200):
        q = rng.uniform(kin.lower, kin.upper)
        for arm in ("left", "right"):
            assert kin.manipulability(q, arm) <= w_max[arm] * 1.01


def test_config_source_and_alert_threshold(kin):
    """With w_max from config the alert fires exactly below lambda_w * w_max."""
    q = kin.ready_posture()
    w = kin.manipulability(q, "left")
    just_above = ManipulabilityConfig(w_max_source="config", w_max={"left": w / 0.2 * 0.999, "right": 1.0})
    just_below = ManipulabilityConfig(w_max_source="config", w_max={"left": w / 0.2 * 1.001, "right": 1.0})
    r1 = ManipulabilityMonitor(kin, just_above).update(q)
    r2 = ManipulabilityMonitor(kin, just_below).update(q)
    assert r1.alert["left"] is False and r2.alert["left"] is True
    assert r1.alert["right"] is True                       # w ~0.034 < 0.2 * 1.0
    assert r1.ratio["left"] == pytest.approx(0.2 / 0.999)


def test_running_source_starts_at_ready_and_grows(kin):
    """The running w_max starts at w(ready) and only increases."""
    monitor = kin.manipulability_monitor(ManipulabilityConfig(w_max_source="running"))
    q = kin.ready_posture()
    assert monitor.w_max["left"] == pytest.approx(kin.manipulability(q, "left"))
    rng = np.random.default_rng(2)
    previous = dict(monitor.w_max)
    for _ in range(50):
        reading = monitor.update(rng.uniform(kin.lower, kin.upper))
        for arm in ("left", "right"):
            assert reading.w_max[arm] >= previous[arm] and reading.w_max[arm] >= reading.w[arm]
        previous = dict(reading.w_max)
    assert monitor.w_max["left"] > kin.manipulability(q, "left")
    monitor.reset()
    assert monitor.w_max["left"] == pytest.approx(kin.manipulability(q, "left"))
    assert set(reading.to_dict()) == {"w", "w_max", "ratio", "alert"}


def test_config_validation():
    """w_max_source='config' without w_max, or a non-positive w_max, is a ConfigError."""
    with pytest.raises(ConfigError, match="w_max"):
        build_config(ManipulabilityConfig, {"w_max_source": "config"})
    with pytest.raises(ConfigError):
        build_config(ManipulabilityConfig, {"w_max_source": "config", "w_max": {"left": 0.0, "right": 1.0}})
    with pytest.raises(ConfigError, match="lambda_w"):
        build_config(ManipulabilityConfig, {"lambda_w": 1.5})


def test_bad_jacobian_is_input_error():
    """A non-finite or ill-shaped Jacobian raises InputError."""
    with pytest.raises(InputError):
        yoshikawa_manipulability(np.zeros((3, 7)))
    j = np.ones((6, 7))
    j[0, 0] = np.nan
    with pytest.raises(InputError):
        yoshikawa_manipulability(j)
