"""Presets, validation errors naming fields, overrides and the Table I ablation table."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from vitac.runtime.errors import ConfigError
from vitac.train.configuration import ABLATIONS, apply_overrides, preset


def test_paper_preset_has_the_paper_settings():
    """paper: 480², chunk 60, d_model 512, 8 heads, ff 3200, 4 encoder layers, latent 32, 15,000 epochs, λ=100."""
    c = preset("paper")
    p = c.policy
    assert (p.top_size, p.tactile_size, p.chunk_size) == ((480, 480), (480, 480), 60)
    assert (p.d_model, p.n_heads, p.dim_feedforward, p.n_encoder_layers, p.latent_dim, p.dropout) == \
        (512, 8, 3200, 4, 32, 0.1)
    assert c.epochs == 15000 and c.loss.lambda_reg == 100 and c.loss.lambda_task == 100
    assert p.backbone_width == 64 and p.n_decoder_layers == 1


def test_small_preset_is_small():
    """small: 96² images, narrow backbones (width 16), and fewer epochs than paper."""
    p = preset("small").policy
    assert p.top_size == (96, 96) and p.backbone_width == 16 and p.d_model < 512
    assert preset("small").epochs < preset("paper").epochs


def test_unknown_preset_and_bad_values_name_the_field():
    """ConfigError names the bad field and value."""
    with pytest.raises(ConfigError, match="config"):
        preset("huge")
    with pytest.raises(ConfigError, match="policy.chunk_size"):
        preset("small", {"policy.chunk_size": 0})
    with pytest.raises(ConfigError, match="policy.no_such_key"):
        preset("small", {"policy.no_such_key": 1})
    with pytest.raises(ConfigError, match="divisible"):
        preset("small", {"policy.n_heads": 5})


def test_preprocessing_size_must_match_network_input():
    """A camera preprocessing size different from the policy's input size is refused."""
    with pytest.raises(ConfigError, match="top"):
        preset("small", {"data.preprocessing": {"top": {"crop": None, "size": (128, 128)}}})
    c = preset("small", {"data.preprocessing": {"top": {"crop": [0, 0, 200, 200], "size": (96, 96)}}})
    assert c.preprocessing_for("top")["crop"] == [0, 0, 200, 200]
    assert tuple(c.preprocessing_for("tactile")["size"]) == (96, 96)


def test_start_frame_switch_reaches_the_top_preprocessing_and_must_agree():
    """``policy.top_start_frame`` sets the top camera's ``start_frame``; a disagreeing one is refused."""
    c = preset("small", {"policy.top_start_frame": True})
    assert c.preprocessing_for("top")["start_frame"] is True
    assert c.preprocessing_for("tactile")["start_frame"] is False
    assert preset("small").preprocessing_for("top")["start_frame"] is False
    cropped = preset("small", {"policy.top_start_frame": True,
                               "data.preprocessing": {"top": {"crop": [0, 0, 200, 200], "size": (96, 96)}}})
    assert cropped.preprocessing_for("top")["start_frame"] is True  # a custom crop follows the switch
    with pytest.raises(ConfigError, match="start_frame"):
        preset("small", {"data.preprocessing": {"top": {"size": (96, 96), "start_frame": True}}})
    with pytest.raises(ConfigError, match="start_frame"):
        preset("small", {"policy.top_start_frame": True,
                         "data.preprocessing": {"tactile": {"size": (96, 96), "start_frame": True}}})


def test_every_table1_ablation_is_a_valid_override():
    """Each Table I row applies cleanly and flips exactly its switch."""
    base = preset("small")
    assert set(ABLATIONS) == {"no_vision", "no_tactile", "no_centre_loss", "no_task_loss", "joint_space"}
    for name, overrides in ABLATIONS.items():
        c = apply_overrides(base, overrides)
        assert c.model_dump() != base.model_dump(), name
    assert apply_overrides(base, ABLATIONS["no_vision"]).policy.cameras == ("tactile",)
    assert apply_overrides(base, ABLATIONS["no_tactile"]).policy.cameras == ("top",)


def test_configuration_imports_without_torch():
    """vitac.train.configuration imports (and builds presets) where torch cannot be imported."""
    code = textwrap.dedent("""
        import importlib.abc, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    raise ImportError("torch blocked")
        sys.meta_path.insert(0, Block())
        from vitac.train.configuration import preset
        print(preset("paper").policy.chunk_size)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "60"
