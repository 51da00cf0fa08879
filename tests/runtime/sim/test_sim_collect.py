"""Tests of expert demonstration collection and the ``vitac sim`` command (runtime/sim/collect.py, cli.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from vitac.cli import main
from vitac.runtime.episode import Episode, list_episodes
from vitac.runtime.errors import EpisodeError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.sim.collect import _jobs, collect, evaluate_expert
from vitac.runtime.sim.seeds import episode_seed
from vitac.runtime.spaces import cartesian_vector

SIZES = dict(image_size=48, tactile_size=96)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """Two demonstrations (a 1D and a 2D object), collected twice into separate folders."""
    out = []
    for run in ("a", "b"):
        d = tmp_path_factory.mktemp(f"collect_{run}")
        paths, trials = collect(d, ["shoelace", "towel"], 1, seed=11, progress=False, **SIZES)
        out.append((paths, trials))
    return out


def test_collect_writes_valid_labelled_episodes(collected):
    """Each file opens, is labelled, holds both state spaces, actions, sim truth and its outcome."""
    paths, trials = collected[0]
    assert [p.name for p in paths] == ["shoelace_000.hdf5", "towel_000.hdf5"]
    assert list_episodes(paths[0].parent) == paths
    kin = YumiKinematics()
    for path, trial in zip(paths, trials):
        with Episode.open(path) as ep:
            n = len(ep)
            assert n > 60 and ep.meta.sim and ep.meta.fps == 30.0 and ep.meta.state_space == "cartesian"
            assert ep.meta.object == trial.object and ep.meta.object_kind == ("1d" if trial.object == "shoelace" else "2d")
            assert ep.image_size("tactile") == (96, 96) and ep.image_size("top") == (48, 48)
            assert ep.meta.extra["tactile_pad"]["image_width_px"] == 96
            np.testing.assert_allclose(ep.timestamps, np.arange(n) / 30.0)
            # state: measured FK pose and the cartesian vector built from it
            np.testing.assert_allclose(ep.ee_pose[5], kin.ee_pose(ep.joint_positions[5]), atol=1e-9)
            np.testing.assert_allclose(ep.qpos, cartesian_vector(ep.ee_pose, ep.gripper), atol=1e-12)
            # actions in both spaces: the joint action reaches the cartesian one through FK
            assert ep.action.shape == ep.action_cartesian.shape == ep.action_joint.shape == (n, 16)
            np.testing.assert_allclose(ep.action_joint[-1, 14:], ep.action[-1, 14:])
            np.testing.assert_allclose(kin.ee_pose(ep.action_joint[40, :14])[7:10], ep.action[40, 7:10], atol=1e-4)
            # simulator truth
            for key in ("arc_length_m", "offset_m", "contact_uv_px", "completion_true", "holding", "expert_stopped"):
                assert key in ep.sim and ep.sim[key].shape[0] == n
            assert np.all(ep.sim["holding"] == 1.0)
            # good but not ideal: the object wanders off the pad centre by more than a millimetre
            assert np.nanmax(np.abs(ep.sim["offset_m"])) > 1e-3
            assert np.all(np.diff(ep.sim["arc_length_m"]) > -1e-3)
            # labels: contact found on every frame, completion rises to 1, close to the sim truth
            lab = ep.labels
            assert lab is not None and lab.has_contact.all()
            assert lab.completion[-1] == pytest.approx(1.0) and lab.completion[0] < 0.3
            assert np.nanmax(np.abs(lab.contact_uv - ep.sim["contact_uv_px"])) < 2.0
            # outcome stored in the file, same as the returned trial
            assert ep.outcome["outcome"] == trial.outcome.value == "success"
            assert ep.outcome["classifier"] == "vitac.runtime.evaluation.outcome"
            assert any(e["kind"] == "expert_stop" for e in ep.events)
            # the expert's sampled parameters are in the metadata, as it drew them
            assert ep.meta.extra["expert"] == ep.outcome["expert"]
            assert ep.tactile_reference is not None and ep.tactile_reference.shape == (96, 96, 3)


def test_collect_is_deterministic_for_a_seed(collected):
    """The same seed writes identical arrays, images and labels."""
    (paths_a, trials_a), (paths_b, trials_b) = collected
    assert trials_a == trials_b
    for pa, pb in zip(paths_a, paths_b):
        with Episode.open(pa) as a, Episode.open(pb) as b:
            for name in ("ee_pose", "joint_positions", "gripper", "qpos", "action", "action_joint", "timestamps"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
            for key in a.sim:
                np.testing.assert_array_equal(a.sim[key], b.sim[key], err_msg=key)
            for cam in ("top", "tactile"):
                np.testing.assert_array_equal(a.images(cam), b.images(cam), err_msg=cam)
            np.testing.assert_array_equal(a.labels.completion, b.labels.completion)


def test_collect_refuses_to_overwrite(collected):
    """Collecting again into a folder with the files raises EpisodeError unless overwrite is set."""
    paths, _ = collected[0]
    with pytest.raises(EpisodeError):
        collect(paths[0].parent, ["shoelace"], 1, seed=11, progress=False, **SIZES)


def test_episode_seeds_are_stable_and_independent_of_the_object_list():
    """Per-episode seeds depend only on (seed, object, index), not on the other objects collected."""
    assert episode_seed(0, "cable", 3) == episode_seed(0, "cable", 3)
    seeds = {episode_seed(s, o, i) for s in (0, 1) for o in ("shoelace", "cable", "rope") for i in range(3)}
    assert len(seeds) == 18
    alone = _jobs(["cable"], 3, 5)
    mixed = [j for j in _jobs(["shoelace", "cable"], 3, 5) if j[0] == "cable"]
    assert alone == mixed


def test_evaluate_expert_in_two_processes_matches_one():
    """Parallel workers give the same trials as a single process."""
    one = evaluate_expert(["rope"], 2, seed=4, image_size=48, tactile_size=96, workers=1, progress=False)
    two = evaluate_expert(["rope"], 2, seed=4, image_size=48, tactile_size=96, workers=2, progress=False)
    assert one == two and len(one) == 2


def test_cli_expert_eval_prints_json_table(capsys):
    """`vitac sim expert-eval --json` prints one JSON document with the outcome table and trials."""
    rc = main(["sim", "expert-eval", "--objects", "napkin", "--episodes", "1", "--image-size", "96",
               "--json", "--no-progress"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["table"]["objects"]["napkin"]["n"] == 1
    assert doc["trials"][0]["object"] == "napkin" and doc["config"]["image_size"] == 96


def test_cli_collect_writes_files_and_prints_the_table(tmp_path, capsys):
    """`vitac sim collect` writes labelled episode files (here with JPEG tactile) and prints the table."""
    rc = main(["sim", "collect", "--out", str(tmp_path), "--objects", "cloth", "--episodes", "1",
               "--image-size", "48", "--tactile-size", "96", "--tactile-codec", "jpeg", "--no-progress"])
    assert rc == 0
    [path] = list_episodes(tmp_path)
    assert path.name == "cloth_000.hdf5"
    with Episode.open(path) as ep:
        assert ep.image_codec("tactile") == "jpeg" and ep.labels is not None
    assert "cloth" in capsys.readouterr().out


def test_cli_rejects_an_unknown_object(capsys):
    """An unknown object name is a clear error naming the known presets, exit status 1."""
    rc = main(["sim", "expert-eval", "--objects", "banana", "--episodes", "1", "--no-progress"])
    assert rc == 1
    assert "banana" in capsys.readouterr().err


def test_set_aside_failures_moves_only_failed_demonstrations(tmp_path):
    """Failed demonstrations go to failed/ (kept, not listed for training); successes stay; nothing is overwritten."""
    import types

    from vitac.runtime.episode.maintenance import list_episodes
    from vitac.runtime.errors import InputError
    from vitac.runtime.evaluation.outcome import Outcome
    from vitac.runtime.sim.cli import set_aside_failures

    paths = [tmp_path / f"towel_{i:03d}_s{i}.hdf5" for i in range(3)]
    for p in paths:
        p.write_bytes(b"x")
    trials = [types.SimpleNamespace(outcome=o) for o in (Outcome.SUCCESS, Outcome.OBJECT_DROPPING, Outcome.SUCCESS)]
    moved = set_aside_failures(paths, trials)
    assert moved == [tmp_path / "failed" / paths[1].name] and moved[0].read_bytes() == b"x"
    assert list_episodes(tmp_path) == [paths[0], paths[2]]
    paths[1].write_bytes(b"y")                                   # a new failure of the same name
    with pytest.raises(InputError, match="failed"):
        set_aside_failures(paths, trials)
    assert moved[0].read_bytes() == b"x" and paths[1].read_bytes() == b"y"
    assert set_aside_failures(paths, trials, overwrite=True) == moved and moved[0].read_bytes() == b"y"
