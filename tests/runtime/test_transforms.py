"""Quaternion and pose conversions round-trip and stay on the qw >= 0 hemisphere."""
from __future__ import annotations

import numpy as np

from vitac.runtime.transforms import canonical_quaternion, matrix_to_pose, pose_to_matrix


def test_pose_matrix_round_trip():
    """pose -> matrix -> pose is the identity for random unit quaternions."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = canonical_quaternion(rng.normal(size=4))
        pose = np.concatenate([rng.normal(size=3), q])
        np.testing.assert_allclose(matrix_to_pose(pose_to_matrix(pose)), pose, atol=1e-10)


def test_canonical_hemisphere():
    """Negative-qw quaternions are flipped, and normalised."""
    q = canonical_quaternion(np.array([-2.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(q, [1, 0, 0, 0])
