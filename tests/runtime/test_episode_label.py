"""A person's outcome label round-trips through the episode file, atomically and validated."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter
from vitac.runtime.evaluation.outcome_label import read_outcome_label, write_outcome_label
from vitac.runtime.errors import EpisodeError, InputError


def _episode(path):
    pose = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, -0.05, 0.2, 1, 0, 0, 0], float)
    with EpisodeWriter(path, EpisodeMeta(sim=False, object="cable", object_kind="1d")) as w:
        for _ in range(3):
            img = np.zeros((16, 16, 3), np.uint8)
            w.append(top=img, tactile=img, ee_pose=pose, joint_positions=np.zeros(14), gripper=np.zeros(2),
                     qpos=np.concatenate([pose, [0, 0]]), action=np.concatenate([pose, [0, 0]]))
    return path


def test_label_round_trip_keeps_the_episode(tmp_path):
    """A written label reads back; the episode's frames and outcome are untouched."""
    path = _episode(tmp_path / "ep.hdf5")
    assert read_outcome_label(path) is None
    stored = write_outcome_label(path, {"outcome": "over_tracing", "notes": "slid off the end"})
    assert read_outcome_label(path) == stored and stored["outcome"] == "over_tracing" and stored["labelled_at"]
    with Episode.open(path) as ep:
        assert len(ep) == 3


def test_unknown_outcome_is_refused_and_file_unchanged(tmp_path):
    """A label outside the paper's classes raises InputError naming `outcome`; nothing is written."""
    path = _episode(tmp_path / "ep.hdf5")
    with pytest.raises(InputError) as e:
        write_outcome_label(path, {"outcome": "great"})
    assert e.value.name == "outcome"
    assert read_outcome_label(path) is None


def test_label_of_a_foreign_file_is_an_episode_error(tmp_path):
    """Labelling a file that is not an episode raises EpisodeError with its path."""
    bad = tmp_path / "x.hdf5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(EpisodeError):
        write_outcome_label(bad, {"outcome": "success"})
