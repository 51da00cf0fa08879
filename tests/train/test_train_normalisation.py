"""Normalisation statistics: training-split moments, std floor, quaternions kept as is, round trip."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.errors import ConfigError, InputError
from vitac.train.normalisation import NormalisationStats


def _arrays(seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(50, 16)) * np.linspace(0.5, 2, 16) + np.arange(16)
    b = rng.normal(size=(30, 16)) + np.arange(16)
    a[:, 15] = b[:, 15].mean()  # a constant element...
    b[:, 15] = a[0, 15]
    return [a, b]


def test_moments_pool_all_frames():
    """mean/std are over all frames of all given episodes."""
    arrays = _arrays()
    stats = NormalisationStats.from_arrays(arrays, arrays, state_space="joint")
    allf = np.concatenate(arrays)
    assert np.allclose(stats.state_mean, allf.mean(0), atol=1e-5)
    assert np.allclose(stats.state_std[:15], allf.std(0)[:15], atol=1e-5)


def test_std_is_floored():
    """An element that never moves gets std = std_floor, not 0."""
    arrays = _arrays()
    stats = NormalisationStats.from_arrays(arrays, arrays, state_space="joint", std_floor=0.05)
    assert stats.state_std[15] == pytest.approx(0.05)
    assert np.all(np.isfinite(stats.normalise_state(arrays[0])))


def test_cartesian_quaternions_are_left_as_is():
    """In the cartesian space quaternion elements have mean 0 and std 1; positions are normalised."""
    arrays = _arrays()
    stats = NormalisationStats.from_arrays(arrays, arrays, state_space="cartesian")
    for sl in (slice(3, 7), slice(10, 14)):
        assert np.all(stats.state_mean[sl] == 0) and np.all(stats.state_std[sl] == 1)
        assert np.all(stats.action_mean[sl] == 0) and np.all(stats.action_std[sl] == 1)
    assert stats.state_mean[0] != 0


def test_round_trip_through_dict_and_denormalise():
    """to_dict/from_dict is lossless and denormalise inverts normalise."""
    arrays = _arrays()
    stats = NormalisationStats.from_arrays(arrays, arrays)
    again = NormalisationStats.from_dict(stats.to_dict())
    assert np.array_equal(again.action_std, stats.action_std)
    x = arrays[0].astype(np.float32)
    assert np.allclose(stats.denormalise_action(stats.normalise_action(x)), x, atol=1e-4)


def test_bad_input_is_named():
    """Non-finite data and malformed dicts raise errors naming the field."""
    bad = np.full((3, 16), np.nan)
    with pytest.raises(InputError, match="states"):
        NormalisationStats.from_arrays([bad], [np.zeros((3, 16))])
    d = NormalisationStats.from_arrays(_arrays(), _arrays()).to_dict()
    d["action_std"][0] = 0.0
    with pytest.raises(ConfigError, match="action_std"):
        NormalisationStats.from_dict(d)
