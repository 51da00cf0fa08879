"""Checkpoint round trip and the errors for a checkpoint that does not match the code or the config."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from vitac.train.checkpoint import CheckpointError, load_checkpoint, read_checkpoint_json, save_checkpoint
from vitac.train.model import ViTacACT
from vitac.train.normalisation import NormalisationStats

from train_fixtures import tiny_config

PREP = {"top": {"crop": None, "size": [32, 32], "interpolation": "area"},
        "tactile": {"crop": [0, 0, 48, 48], "size": [32, 32], "interpolation": "area"}}


def _saved(tmp_path, **overrides):
    torch.manual_seed(0)
    cfg = tiny_config(**overrides)
    model = ViTacACT(cfg.policy).eval()
    rng = np.random.default_rng(0)
    stats = NormalisationStats.from_arrays([rng.normal(size=(20, 16))], [rng.normal(size=(20, 16))])
    path = save_checkpoint(tmp_path / "ckpt", model, stats, preprocessing=PREP,
                           train_config=cfg.model_dump(mode="json"), dataset_fingerprint="sha256:abc", epoch=3,
                           step=30, val_loss=0.5)
    return path, model, cfg, stats


def test_round_trip_gives_identical_outputs_and_metadata(tmp_path):
    """A loaded checkpoint predicts exactly what the saved model did and returns config, stats, extra."""
    path, model, cfg, stats = _saved(tmp_path)
    loaded, policy, stats2, extra = load_checkpoint(path)
    assert policy == cfg.policy
    assert np.array_equal(stats2.action_mean, stats.action_mean)
    assert extra["preprocessing"] == PREP and extra["dataset_fingerprint"] == "sha256:abc"
    assert extra["epoch"] == 3 and extra["val_loss"] == 0.5 and len(extra["state_names"]) == 16
    x = (torch.randn(2, 16), torch.randn(2, 3, 32, 32), torch.randn(2, 3, 32, 32))
    with torch.no_grad():
        a1, c1 = model(*x)
        a2, c2 = loaded(*x)
    assert torch.equal(a1, a2) and torch.equal(c1, c2)
    assert not loaded.training


def test_saving_replaces_atomically_and_leaves_no_temporaries(tmp_path):
    """Saving twice under one name leaves exactly one checkpoint directory and no temporary files."""
    _saved(tmp_path)
    _saved(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_unknown_and_missing_config_keys_are_named(tmp_path):
    """A checkpoint written by other code (extra or missing policy keys) fails naming those keys."""
    path, *_ = _saved(tmp_path)
    doc = json.loads((path / "checkpoint.json").read_text())
    doc["policy"]["use_flux_capacitor"] = True
    del doc["policy"]["latent_dim"]
    (path / "checkpoint.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert "use_flux_capacitor" in str(exc.value) and "latent_dim" in str(exc.value)
    assert len(exc.value.differences) == 2


def test_a_checkpoint_from_before_the_start_frame_loads_as_one_frame(tmp_path):
    """A policy key added later (``top_start_frame``) may be absent: it loads with the old behaviour."""
    path, model, cfg, _ = _saved(tmp_path)
    doc = json.loads((path / "checkpoint.json").read_text())
    del doc["policy"]["top_start_frame"]
    (path / "checkpoint.json").write_text(json.dumps(doc))
    _, policy, _, _ = load_checkpoint(path)
    assert policy == cfg.policy and policy.top_start_frame is False


def test_expected_config_differences_are_named(tmp_path):
    """load_checkpoint(expected=...) lists every differing key with both values."""
    path, _, cfg, _ = _saved(tmp_path)
    other = cfg.policy.model_copy(update={"d_model": 64, "use_tactile": False})
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path, expected=other)
    msg = str(exc.value)
    assert "policy.d_model: 64 -> 32" in msg and "policy.use_tactile: False -> True" in msg


def test_weights_that_do_not_fit_the_config_are_named(tmp_path):
    """Weights from another architecture fail naming the missing, unexpected and mis-shaped tensors."""
    path, *_ = _saved(tmp_path)
    doc = json.loads((path / "checkpoint.json").read_text())
    doc["policy"]["use_completion_head"] = False
    doc["policy"]["dim_feedforward"] = 128
    (path / "checkpoint.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    diffs = exc.value.differences
    assert any(d.startswith("unexpected tensor completion_head") for d in diffs)
    assert any("linear1.weight" in d and d.startswith("shape of") for d in diffs)


def test_foreign_or_missing_directory_is_refused(tmp_path):
    """Not a checkpoint directory, or another format/version, raises CheckpointError."""
    with pytest.raises(CheckpointError, match="expected a directory"):
        read_checkpoint_json(tmp_path)
    path, *_ = _saved(tmp_path)
    doc = json.loads((path / "checkpoint.json").read_text())
    doc["version"] = 99
    (path / "checkpoint.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="version"):
        load_checkpoint(path)
