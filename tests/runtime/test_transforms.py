"""Quaternions, rotations and poses: identities, inverses, the qw >= 0 hemisphere, round trips, known values."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.transforms import (align_quaternion_signs, canonical_quaternion, matrix_to_pose,
                                      matrix_to_quaternion, pose_to_matrix, quaternion_angle_between,
                                      quaternion_to_matrix, rotation_about_axis, rotation_about_z,
                                      rotation_angle_between, rotation_vector_between, slerp)

ID = np.array([1.0, 0.0, 0.0, 0.0])


def _about(axis, angle: float) -> np.ndarray:
    """Quaternion of ``angle`` [rad] about ``axis`` (written out here, independent of the module)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])


def _random_quaternions(n: int, seed: int) -> np.ndarray:
    return canonical_quaternion(np.random.default_rng(seed).normal(size=(n, 4)))


# ---------------------------------------------------------------------------- canonical_quaternion
def test_canonical_hemisphere():
    """Negative-qw quaternions are flipped, and normalised."""
    q = canonical_quaternion(np.array([-2.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(q, [1, 0, 0, 0])


def test_canonical_quaternion_is_unit_on_qw_nonnegative_and_keeps_the_rotation():
    """A batch comes back unit, with qw >= 0, each +-q/|q| of its input."""
    q = np.random.default_rng(1).normal(size=(500, 4)) * 3.0
    c = canonical_quaternion(q)
    np.testing.assert_allclose(np.linalg.norm(c, axis=-1), 1.0, atol=1e-12)
    assert np.all(c[:, 0] >= 0.0)
    np.testing.assert_allclose(np.abs(np.sum(c * q, axis=-1)), np.linalg.norm(q, axis=-1), rtol=1e-12)
    np.testing.assert_allclose(canonical_quaternion(c), c, atol=1e-15)


@pytest.mark.parametrize("bad", [np.zeros(4), np.array([np.nan, 0.0, 0.0, 1.0]), np.array([np.inf, 0, 0, 0])])
def test_canonical_quaternion_refuses_zero_and_non_finite_norms(bad):
    """A zero or non-finite quaternion raises InputError naming 'quaternion'."""
    with pytest.raises(InputError, match="quaternion"):
        canonical_quaternion(bad)


# ---------------------------------------------------------------------------- align_quaternion_signs
def test_aligned_quaternions_share_the_reference_hemisphere_and_only_change_sign():
    """Every aligned quaternion has <q, ref> >= 0 and equals +-its input; the reference is kept."""
    q = _random_quaternions(200, 2)
    ref = q[-1]
    a = align_quaternion_signs(q, ref)
    assert np.all(a @ ref >= 0.0)
    np.testing.assert_array_equal(np.abs(a), np.abs(q))
    np.testing.assert_array_equal(a[-1], ref)
    np.testing.assert_array_equal(align_quaternion_signs(-q, ref), a)


# ---------------------------------------------------------------------------- quaternion_angle_between
def test_quaternion_angle_is_zero_for_identity_and_for_the_opposite_sign():
    """angle(q, q) = angle(q, -q) = 0: q and -q are the same rotation."""
    for q in _random_quaternions(50, 3):
        assert quaternion_angle_between(q, q) == pytest.approx(0.0, abs=2e-7)
        assert quaternion_angle_between(q, -q) == pytest.approx(0.0, abs=2e-7)


@pytest.mark.parametrize("angle", [0.1, 1.0, 2.5, np.pi - 1e-3])
def test_quaternion_angle_of_a_known_rotation(angle):
    """A rotation of theta about an axis is theta [rad] away from the identity, from either side."""
    q = _about([0.3, -0.5, 0.8], angle)
    assert quaternion_angle_between(ID, q) == pytest.approx(angle, rel=1e-9)
    assert quaternion_angle_between(q, ID) == pytest.approx(angle, rel=1e-9)


def test_quaternion_angle_matches_the_geodesic_angle_of_the_matrices_batched():
    """The batched quaternion angle equals rotation_angle_between of the matrices, shape (n,)."""
    q0, q1 = _random_quaternions(300, 4), _random_quaternions(300, 5)
    angles = quaternion_angle_between(q0, q1)
    assert angles.shape == (300,)
    expected = [rotation_angle_between(quaternion_to_matrix(a), quaternion_to_matrix(b)) for a, b in zip(q0, q1)]
    np.testing.assert_allclose(angles, expected, atol=1e-7)


# ---------------------------------------------------------------------------- slerp
def test_slerp_end_points_are_the_canonical_inputs():
    """slerp(q0, q1, 0) = q0 and slerp(q0, q1, 1) = q1 (both canonicalised)."""
    q0, q1 = _random_quaternions(100, 6), _random_quaternions(100, 7)
    for a, b in zip(q0, q1):
        np.testing.assert_allclose(slerp(a, b, 0.0), a, atol=1e-12)
        d = slerp(a, b, 1.0)
        np.testing.assert_allclose(d * np.sign(d @ b), b, atol=1e-12)
        assert d[0] >= 0.0


def test_slerp_takes_the_short_way_for_opposite_sign_quaternions():
    """q and -q are the same rotation: slerp between them stays put."""
    q = np.array([0.8, 0.6, 0.0, 0.0])
    np.testing.assert_allclose(slerp(q, -q, 0.5), q, atol=1e-12)


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 0.9, 1.0])
def test_slerp_turns_a_known_rotation_proportionally_about_its_axis(fraction):
    """Between I and a 2 rad turn about z, slerp at f is the 2 f rad turn about z."""
    q = slerp(ID, _about([0, 0, 1], 2.0), fraction)
    np.testing.assert_allclose(q, _about([0, 0, 1], 2.0 * fraction), atol=1e-12)


def test_slerp_moves_at_constant_angular_speed():
    """Finite differences of the angle along the arc equal the total angle (constant speed)."""
    q0, q1 = _random_quaternions(20, 8), _random_quaternions(20, 9)
    h = 1e-4
    for a, b in zip(q0, q1):
        theta = quaternion_angle_between(a, b)
        for f in (0.2, 0.5, 0.8):
            ahead, behind = slerp(a, b, f + h), slerp(a, b, f - h)
            rate = (quaternion_angle_between(a, ahead) - quaternion_angle_between(a, behind)) / (2 * h)
            assert rate == pytest.approx(theta, rel=1e-5)


def test_slerp_of_nearly_equal_quaternions_is_unit_and_between_them():
    """The linear branch (dot > 0.9995) still returns a unit quaternion on the short arc."""
    a = _about([1, 0, 0], 0.01)
    b = _about([1, 0, 0], 0.02)
    m = slerp(a, b, 0.5)
    assert np.linalg.norm(m) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(m, _about([1, 0, 0], 0.015), atol=1e-9)


# ---------------------------------------------------------------------------- quaternion <-> matrix
def test_identity_quaternion_is_the_identity_matrix():
    """(1, 0, 0, 0) <-> I."""
    np.testing.assert_array_equal(quaternion_to_matrix(ID), np.eye(3))
    np.testing.assert_array_equal(matrix_to_quaternion(np.eye(3)), ID)


def test_quaternion_matrix_is_a_rotation_the_same_for_q_and_minus_q():
    """R(q) is orthonormal with det 1, R(-q) = R(q), and R(q^-1) = R(q)^T."""
    for q in _random_quaternions(100, 10):
        r = quaternion_to_matrix(q)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(quaternion_to_matrix(-q), r, atol=1e-15)
        conj = q * np.array([1.0, -1.0, -1.0, -1.0])
        np.testing.assert_allclose(quaternion_to_matrix(conj), r.T, atol=1e-12)


def test_quaternion_matrix_of_a_known_rotation():
    """A 90 deg turn about z maps x to y."""
    np.testing.assert_allclose(quaternion_to_matrix(_about([0, 0, 1], np.pi / 2)), rotation_about_z(np.pi / 2),
                               atol=1e-15)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
def test_matrix_quaternion_round_trip_in_every_branch(axis):
    """q -> R -> q is the identity, for small turns (trace branch) and near-pi turns (diagonal branches)."""
    for angle in (0.3, 2.9, np.pi - 1e-6):
        q = canonical_quaternion(_about(axis, angle))
        np.testing.assert_allclose(matrix_to_quaternion(quaternion_to_matrix(q)), q, atol=1e-9)


def test_matrix_quaternion_round_trip_random():
    """q -> R -> q is the identity for random canonical quaternions (qw >= 0 out)."""
    for q in _random_quaternions(300, 11):
        back = matrix_to_quaternion(quaternion_to_matrix(q))
        np.testing.assert_allclose(back, q, atol=1e-10)
        assert back[0] >= 0.0


# ---------------------------------------------------------------------------- poses
def test_pose_matrix_round_trip():
    """pose -> matrix -> pose is the identity for random unit quaternions."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = canonical_quaternion(rng.normal(size=4))
        pose = np.concatenate([rng.normal(size=3), q])
        np.testing.assert_allclose(matrix_to_pose(pose_to_matrix(pose)), pose, atol=1e-10)


def test_pose_matrix_inverse_undoes_the_transform():
    """T @ inv(T) = I and p_b = T @ p_a maps the frame origin to the pose position."""
    pose = np.concatenate([[0.4, -0.1, 0.2], _about([0.2, 1.0, -0.3], 0.7)])
    t = pose_to_matrix(pose)
    np.testing.assert_allclose(t @ np.linalg.inv(t), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(t @ np.array([0, 0, 0, 1.0]), [0.4, -0.1, 0.2, 1.0])


def test_pose_to_matrix_refuses_a_bad_pose():
    """A non-finite or wrong-length pose raises InputError naming 'pose'."""
    with pytest.raises(InputError, match="pose"):
        pose_to_matrix(np.full(7, np.nan))
    with pytest.raises(InputError, match="pose"):
        pose_to_matrix(np.zeros(6))


# ---------------------------------------------------------------------------- rotation matrices
def test_rotation_angle_between_identity_inverse_and_a_known_value():
    """angle(R, R) = 0, angle(I, R_z(0.8)) = 0.8 = angle(R_z(0.8), I)."""
    r = rotation_about_z(0.8)
    assert rotation_angle_between(r, r) == pytest.approx(0.0, abs=1e-7)
    assert rotation_angle_between(np.eye(3), r) == pytest.approx(0.8)
    assert rotation_angle_between(r, np.eye(3)) == pytest.approx(0.8)


def test_rotation_vector_of_identity_is_zero_and_of_a_known_turn_is_its_axis_angle():
    """log(I) = 0; between I and a 0.6 rad turn about z the rotation vector is (0, 0, 0.6)."""
    q = _random_quaternions(1, 12)[0]
    np.testing.assert_array_equal(rotation_vector_between(q, q), np.zeros(3))
    np.testing.assert_allclose(rotation_vector_between(ID, _about([0, 0, 1], 0.6)), [0, 0, 0.6], atol=1e-12)


def test_rotation_vector_is_in_the_world_frame_and_inverts_with_the_swap():
    """R1 = exp([w]) R0 (world frame), w(q1, q0) = -w(q0, q1) and |w| = angle(q0, q1)."""
    q0, q1 = _random_quaternions(100, 13), _random_quaternions(100, 14)
    for a, b in zip(q0, q1):
        w = rotation_vector_between(a, b)
        theta = float(np.linalg.norm(w))
        if theta > 3.0:  # the axis is ill-conditioned near pi
            continue
        np.testing.assert_allclose(rotation_about_axis(w, theta) @ quaternion_to_matrix(a), quaternion_to_matrix(b),
                                   atol=1e-7)
        np.testing.assert_allclose(rotation_vector_between(b, a), -w, atol=1e-7)
        assert theta == pytest.approx(quaternion_angle_between(a, b), abs=1e-7)


def test_rotation_vector_is_the_finite_difference_angular_velocity():
    """For q(t) turning at 0.9 rad/s about an axis, w(q(t), q(t + h)) / h is that angular velocity."""
    axis = np.array([0.6, 0.0, 0.8])
    q0 = _about([1, 2, 3], 0.4)
    h = 1e-3
    qt = matrix_to_quaternion(rotation_about_axis(axis, 0.9 * h) @ quaternion_to_matrix(q0))
    np.testing.assert_allclose(rotation_vector_between(q0, qt) / h, 0.9 * axis, atol=1e-6)


def test_rotation_about_axis_fixes_its_axis_and_composes():
    """R(a, t) a = a, R(a, t1) R(a, t2) = R(a, t1 + t2), R(a, -t) = R(a, t)^T, the axis need not be unit."""
    rng = np.random.default_rng(15)
    for _ in range(50):
        a = rng.normal(size=3)
        t1, t2 = rng.uniform(-3, 3, 2)
        r = rotation_about_axis(a * 5.0, t1)
        np.testing.assert_allclose(r @ a, a, atol=1e-12)
        np.testing.assert_allclose(r @ rotation_about_axis(a, t2), rotation_about_axis(a, t1 + t2), atol=1e-12)
        np.testing.assert_allclose(rotation_about_axis(a, -t1), r.T, atol=1e-12)
        assert rotation_angle_between(np.eye(3), r) == pytest.approx(abs(t1), abs=1e-7)


def test_rotation_about_axis_derivative_is_the_cross_product_matrix():
    """Finite difference: dR/dt at t = 0 is [a]_x, so dR/dt v = a x v."""
    a = np.array([0.2, -0.7, 0.5])
    a = a / np.linalg.norm(a)
    h = 1e-6
    d = (rotation_about_axis(a, h) - rotation_about_axis(a, -h)) / (2 * h)
    v = np.array([1.0, 2.0, -0.5])
    np.testing.assert_allclose(d @ v, np.cross(a, v), atol=1e-8)


def test_rotation_about_z_is_rotation_about_axis_z_and_maps_x_to_y():
    """R_z(pi/2) x = y, and R_z(t) = rotation_about_axis(z, t)."""
    np.testing.assert_allclose(rotation_about_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    for t in (-2.0, 0.0, 0.3, 3.1):
        np.testing.assert_allclose(rotation_about_z(t), rotation_about_axis([0, 0, 1], t), atol=1e-15)
