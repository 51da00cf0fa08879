"""Training samples: random starts, pad mask, centre weights, completion padding, split, state spaces."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from vitac.runtime.episode import EpisodeMeta, EpisodeWriter
from vitac.runtime.errors import EpisodeError
from vitac.train.dataset import ChunkDataset, dataset_fingerprint, load_episode, split_episodes
from vitac.train.normalisation import NormalisationStats

from train_fixtures import synthetic_data, write_episode  # noqa: F401 - fixture

PREP = {"top": {"crop": None, "size": (32, 32)}, "tactile": {"crop": None, "size": (32, 32)}}


def _dataset(paths, k=8, shift=0, fixed_seed=3, cache=True, state_space="cartesian"):
    eps = [load_episode(p, state_space, PREP, ("top", "tactile"), cache) for p in paths]
    stats = NormalisationStats.from_arrays([e.state for e in eps], [e.action for e in eps], state_space)
    return ChunkDataset(eps, stats, k, PREP, ("top", "tactile"), samples_per_episode=1,
                        centre_weight_shift=shift, fixed_seed=fixed_seed), eps, stats


def _at(ds, i, t):
    ds.fixed_starts[i] = t
    return ds[i]


def test_sample_shapes_and_dtypes(synthetic_data):
    """A sample has the documented shapes; images are preprocessed uint8 HWC."""
    ds, _, _ = _dataset(sorted(synthetic_data.glob("*.hdf5")))
    s = ds[0]
    assert s["state"].shape == (16,) and s["actions"].shape == (8, 16)
    assert s["action_is_pad"].dtype == torch.bool and s["centre_weight"].shape == (8,)
    assert s["top"].shape == (32, 32, 3) and s["top"].dtype == torch.uint8


def test_chunk_past_the_end_is_padded_and_masked(synthetic_data):
    """Starting 3 frames before the end: 3 valid steps, the rest padded with zeros and masked."""
    paths = sorted(synthetic_data.glob("*.hdf5"))
    ds, eps, stats = _dataset(paths)
    n = len(eps[0])
    s = _at(ds, 0, n - 3)
    assert s["action_is_pad"].tolist() == [False] * 3 + [True] * 5
    assert torch.all(s["actions"][3:] == 0)
    assert np.allclose(s["actions"][:3].numpy(), stats.normalise_action(eps[0].action[n - 3:]), atol=1e-6)
    assert torch.all(s["completion"][3:] == float(eps[0].completion[-1]))


def test_state_and_labels_match_the_start_frame(synthetic_data):
    """state is s_t normalised; centre weights are w_{t..t+k-1} (or shifted by one with shift=1)."""
    paths = sorted(synthetic_data.glob("*.hdf5"))
    ds, eps, stats = _dataset(paths)
    s = _at(ds, 1, 5)
    assert np.allclose(s["state"].numpy(), stats.normalise_state(eps[1].state[5]), atol=1e-6)
    assert np.allclose(s["centre_weight"].numpy(), eps[1].centre_weight[5:13])
    assert np.allclose(s["completion"].numpy(), eps[1].completion[5:13])
    ds1, _, _ = _dataset(paths, shift=1)
    assert np.allclose(_at(ds1, 1, 5)["centre_weight"].numpy(), eps[1].centre_weight[6:14])


def test_training_starts_are_random_and_validation_starts_fixed(synthetic_data):
    """Without fixed_seed starts vary between passes; with it they repeat."""
    paths = sorted(synthetic_data.glob("*.hdf5"))
    train, _, _ = _dataset(paths, fixed_seed=None)
    torch.manual_seed(0)
    states = {tuple(train[0]["state"].numpy().round(5)) for _ in range(10)}
    assert len(states) > 1
    val, _, _ = _dataset(paths, fixed_seed=5)
    assert torch.equal(val[2]["state"], val[2]["state"])


def _start_of(sample, ep, stats) -> int:
    """The start frame ``t`` of a sample: the row of the episode's normalised state it carries."""
    rows = stats.normalise_state(ep.state)
    return int(np.argmin(np.abs(rows - sample["state"].numpy()).sum(axis=1)))


@pytest.mark.parametrize("share", [0.0, 0.5])
def test_start_share_draws_that_share_from_the_first_window(synthetic_data, share):
    """With start_share p and a 0.2 s window (6 of 40 frames at 30 fps), p + (1 - p)·6/40 of the
    fresh starts fall in frames 0-5, every frame of the window is drawn, and the fixed
    (validation) starts are the uniform ones."""
    paths = sorted(synthetic_data.glob("*.hdf5"))
    eps = [load_episode(p, "cartesian", PREP, ("top", "tactile"), True) for p in paths]
    stats = NormalisationStats.from_arrays([e.state for e in eps], [e.action for e in eps], "cartesian")
    make = dict(stats=stats, chunk_size=8, preprocessing=PREP, cameras=("top", "tactile"), samples_per_episode=1,
                start_share=share, start_window_s=0.2)
    train = ChunkDataset(eps, fixed_seed=None, **make)
    torch.manual_seed(0)
    starts = np.array([_start_of(train[1], eps[1], stats) for _ in range(2000)])
    expected = share + (1 - share) * 6 / 40
    assert abs(np.mean(starts < 6) - expected) < 0.05
    assert set(starts[starts < 6]) == set(range(6))
    assert starts.max() > 30  # the rest of the episode is still drawn
    val = ChunkDataset(eps, fixed_seed=7, **make)
    uniform = ChunkDataset(eps, fixed_seed=7, **{**make, "start_share": 0.0})
    assert val.fixed_starts == uniform.fixed_starts


@pytest.mark.parametrize("share, window, field", [(1.0, 1.0, "data.start_share"), (-0.1, 1.0, "data.start_share"),
                                                  (0.5, 0.0, "data.start_window_s")])
def test_bad_start_share_is_refused_naming_the_field(synthetic_data, share, window, field):
    """A share outside [0, 1) or an empty window is a ConfigError naming its field."""
    from vitac.runtime.errors import ConfigError

    paths = sorted(synthetic_data.glob("*.hdf5"))[:1]
    eps = [load_episode(p, "cartesian", PREP, ("top", "tactile"), True) for p in paths]
    stats = NormalisationStats.from_arrays([e.state for e in eps], [e.action for e in eps], "cartesian")
    with pytest.raises(ConfigError, match=field):
        ChunkDataset(eps, stats, 8, PREP, ("top", "tactile"), start_share=share, start_window_s=window)


def test_lazy_images_equal_cached_images(synthetic_data):
    """Reading frames from the file on demand gives the same pixels as the in-memory cache."""
    paths = sorted(synthetic_data.glob("*.hdf5"))[:1]
    cached, _, _ = _dataset(paths, cache=True)
    lazy, _, _ = _dataset(paths, cache=False)
    assert torch.equal(cached[0]["tactile"], lazy[0]["tactile"])


def test_split_is_by_episode_and_reproducible(tmp_path):
    """Train and val episode sets are disjoint, cover everything and depend only on the seed."""
    paths = [tmp_path / f"e{i}.hdf5" for i in range(10)]
    train, val = split_episodes(paths, 0.2, seed=1)
    assert len(val) == 2 and not set(train) & set(val) and set(train) | set(val) == set(paths)
    assert split_episodes(paths, 0.2, seed=1) == (train, val)
    assert split_episodes(paths[:1], 0.5, seed=1) == (paths[:1], [])


def test_joint_space_uses_joint_state_and_leader_joint_actions(synthetic_data):
    """The joint-space ablation reads joint positions + grippers and /action_raw/joint."""
    path = sorted(synthetic_data.glob("*.hdf5"))[0]
    from vitac.runtime.episode import Episode

    e = load_episode(path, "joint", PREP, ("top",), cache_images=False)
    with Episode.open(path) as ep:
        assert np.allclose(e.state[:, :14], ep.joint_positions)
        assert np.allclose(e.action, ep.action_joint)


def test_unlabelled_episode_is_refused(tmp_path):
    """An episode without /labels raises EpisodeError telling to run `vitac label`."""
    path = tmp_path / "raw.hdf5"
    with EpisodeWriter(path, EpisodeMeta(sim=True, object="x", object_kind="1d")) as w:
        z = np.zeros(16)
        z[3] = z[10] = 1.0
        w.append(top=np.zeros((32, 32, 3), np.uint8), tactile=np.zeros((32, 32, 3), np.uint8), ee_pose=z[:14],
                 joint_positions=np.zeros(14), gripper=np.zeros(2), qpos=z, action=z)
    with pytest.raises(EpisodeError, match="vitac label"):
        load_episode(path, "cartesian", PREP, ("top",), True)


def test_fingerprint_changes_with_data(tmp_path):
    """The dataset fingerprint differs when the episodes differ and repeats when they do not."""
    a = write_episode(tmp_path / "a.hdf5", n=12, seed=0)
    (tmp_path / "other").mkdir()
    b = write_episode(tmp_path / "other" / "a.hdf5", n=12, seed=1)  # same name, other data
    ea, eb = (load_episode(p, "cartesian", PREP, (), False) for p in (a, b))
    assert dataset_fingerprint([ea]) == dataset_fingerprint([ea])
    assert dataset_fingerprint([ea]) != dataset_fingerprint([eb])


@pytest.mark.parametrize("cache", [True, False])
def test_start_frame_sample_is_frame_t_beside_frame_0(synthetic_data, cache):
    """With ``start_frame`` the top image is ``[frame t | frame 0]``; the tactile stays one frame."""
    prep = {"top": {**PREP["top"], "start_frame": True}, "tactile": PREP["tactile"]}
    paths = sorted(synthetic_data.glob("*.hdf5"))
    eps = [load_episode(p, "cartesian", prep, ("top", "tactile"), cache) for p in paths]
    stats = NormalisationStats.from_arrays([e.state for e in eps], [e.action for e in eps])
    ds = ChunkDataset(eps, stats, 8, prep, ("top", "tactile"), fixed_seed=3)
    plain, _, _ = _dataset(paths, cache=True)
    s, t0, t5 = _at(ds, 1, 5), _at(plain, 1, 0), _at(plain, 1, 5)
    assert s["top"].shape == (32, 64, 3) and s["tactile"].shape == (32, 32, 3)
    np.testing.assert_array_equal(s["top"][:, :32].numpy(), t5["top"].numpy())
    np.testing.assert_array_equal(s["top"][:, 32:].numpy(), t0["top"].numpy())
    assert not np.array_equal(t0["top"].numpy(), t5["top"].numpy())  # the halves are different frames
