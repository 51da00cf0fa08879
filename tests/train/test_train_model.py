"""ViTacACT shapes, inference entry point, ablation switches and the torchvision-compatible ResNet18."""
from __future__ import annotations

import pytest
import torch

from vitac.runtime.errors import ConfigError, InputError
from vitac.train.model import PolicyPrediction, ViTacACT
from vitac.train.positional import sinusoidal_1d, sinusoidal_2d
from vitac.train.resnet import FrozenBatchNorm2d, ResNet18, load_pretrained

from train_fixtures import tiny_config


def _inputs(cfg, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    (tw, th), (cw, ch) = cfg.top_size, cfg.tactile_size
    return (torch.randn(b, 16, generator=g), torch.randn(b, 3, th, tw, generator=g),
            torch.randn(b, 3, ch, cw, generator=g))


def _model(**overrides):
    torch.manual_seed(0)
    cfg = tiny_config(**overrides).policy
    return ViTacACT(cfg).eval(), cfg


def test_inference_shapes_and_completion_range():
    """forward(state, top, tactile) -> actions (B, k, 16), completion (B, k) in [0, 1]."""
    model, cfg = _model()
    with torch.no_grad():
        actions_hat, completion_hat = model(*_inputs(cfg, b=3))
    assert actions_hat.shape == (3, cfg.chunk_size, 16)
    assert completion_hat.shape == (3, cfg.chunk_size)
    assert torch.all((completion_hat >= 0) & (completion_hat <= 1))


def test_inference_is_deterministic_with_zero_latent():
    """In eval mode the same inputs give the same chunk (z = 0, no sampling)."""
    model, cfg = _model()
    x = _inputs(cfg)
    with torch.no_grad():
        a1, c1 = model(*x)
        a2, c2 = model(*x)
    assert torch.equal(a1, a2) and torch.equal(c1, c2)


def test_training_mode_returns_posterior():
    """With actions, forward returns μ and log σ² of the style latent (B, latent)."""
    model, cfg = _model()
    s, t, ta = _inputs(cfg)
    pred = model(s, t, ta, actions=torch.randn(2, cfg.chunk_size, 16),
                 action_is_pad=torch.zeros(2, cfg.chunk_size, dtype=torch.bool))
    assert isinstance(pred, PolicyPrediction)
    assert pred.mu.shape == (2, cfg.latent_dim) and pred.log_sigma_x2.shape == (2, cfg.latent_dim)


def test_padded_actions_do_not_reach_the_posterior():
    """Changing actions on padded steps leaves μ unchanged (key mask in the CVAE encoder)."""
    model, cfg = _model()
    s = torch.randn(1, 16)
    k = cfg.chunk_size
    pad = torch.arange(k)[None] >= k // 2
    a = torch.randn(1, k, 16)
    b = a.clone()
    b[0, k // 2:] += 100.0
    mu_a, _ = model.encode_style(s, a, pad)
    mu_b, _ = model.encode_style(s, b, pad)
    assert torch.allclose(mu_a, mu_b, atol=1e-5)
    b[0, 0] += 1.0
    mu_c, _ = model.encode_style(s, b, pad)
    assert not torch.allclose(mu_a, mu_c, atol=1e-5)


def test_cameras_have_separate_backbones_and_modality_embeddings():
    """Top and tactile each have their own ResNet18 (no shared weights) and modality embedding."""
    model, _ = _model()
    assert set(model.backbones) == {"top", "tactile"}
    assert model.backbones["top"].conv1.weight.data_ptr() != model.backbones["tactile"].conv1.weight.data_ptr()
    assert set(model.modality) == {"top", "tactile"}
    assert not torch.equal(model.modality["top"], model.modality["tactile"])


@pytest.mark.parametrize("switch,camera,index", [("policy.use_vision", "top", 1), ("policy.use_tactile", "tactile", 2)])
def test_ablated_camera_is_not_read(switch, camera, index):
    """With a camera ablated it has no backbone and its input has no effect and gets no gradient."""
    model, cfg = _model(**{switch: False})
    assert camera not in model.backbones
    x = list(_inputs(cfg))
    x[index] = x[index].clone().requires_grad_(True)
    a1, c1 = model(*x)
    (a1.sum() + c1.sum()).backward()
    assert x[index].grad is None
    y = list(x)
    y[index] = torch.full((1, 1, 1, 3), float("nan"))  # not even the shape matters
    with torch.no_grad():
        a2, _ = model(*y)
    assert torch.allclose(a1.detach(), a2)


def test_other_camera_still_matters_when_one_is_ablated():
    """The remaining camera does change the output (the switch removes only its own input)."""
    model, cfg = _model(**{"policy.use_vision": False})
    s, t, ta = _inputs(cfg)
    with torch.no_grad():
        a1, _ = model(s, t, ta)
        a2, _ = model(s, t, ta + 1.0)
    assert not torch.allclose(a1, a2)


def test_no_task_loss_removes_completion_head():
    """use_completion_head=False: no completion parameters and completion_hat is None."""
    model, cfg = _model(**{"policy.use_completion_head": False})
    assert model.completion_head is None
    assert not any("completion" in n for n, _ in model.named_parameters())
    with torch.no_grad():
        _, completion_hat = model(*_inputs(cfg))
    assert completion_hat is None


def test_check_inputs_names_bad_tensor():
    """check_inputs raises InputError naming the wrongly shaped input."""
    model, cfg = _model()
    s, t, ta = _inputs(cfg)
    with pytest.raises(InputError, match="tactile"):
        model.check_inputs(s, t, ta[:, :, :16])
    with pytest.raises(InputError, match="state"):
        model.check_inputs(s[:, :15], t, ta)


def test_start_frame_model_reads_both_halves_of_a_double_width_top_image():
    """With ``top_start_frame`` the top input is (B, 3, H, 2W); the start half changes the chunk."""
    model, cfg = _model(**{"policy.top_start_frame": True})
    s, t, ta = _inputs(cfg)
    with pytest.raises(InputError, match="top.*64"):
        model.check_inputs(s, t, ta)  # one frame wide: the start frame is missing
    wide = torch.cat([t, torch.randn_like(t)], dim=3)
    model.check_inputs(s, wide, ta)
    other = wide.clone()
    other[..., cfg.top_size[0]:] = torch.randn_like(t)  # same current frame, another start frame
    with torch.no_grad():
        a0, c0 = model(s, wide, ta)
        a1, c1 = model(s, other, ta)
    assert a0.shape == (2, cfg.chunk_size, 16) and not torch.allclose(a0, a1)


def test_resnet18_parameter_names_match_torchvision():
    """Trunk names follow torchvision (conv1, bn1, layerN.M.convK, layerN.0.downsample.{0,1})."""
    names = set(ResNet18(64, "batch").state_dict())
    for key in ("conv1.weight", "bn1.running_mean", "layer1.0.conv1.weight", "layer1.1.bn2.bias",
                "layer2.0.downsample.0.weight", "layer2.0.downsample.1.running_var", "layer4.1.conv2.weight"):
        assert key in names
    n_params = sum(p.numel() for p in ResNet18(64, "batch").parameters())
    assert n_params == 11176512  # torchvision resnet18 (11,689,512) minus fc (513,000)


def test_pretrained_weights_load_by_name(tmp_path):
    """A torchvision-style state dict (with fc and num_batches_tracked) loads into both norm kinds."""
    torch.manual_seed(1)
    src = ResNet18(64, "batch")
    state = dict(src.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    torch.save(state, tmp_path / "resnet18.pth")
    for norm in ("frozen", "batch"):
        dst = ResNet18(64, norm)
        load_pretrained(dst, tmp_path / "resnet18.pth")
        assert torch.equal(dst.layer3[1].conv1.weight,
                           src.layer3[1].conv1.weight)
        assert torch.equal(dst.bn1.running_var, src.bn1.running_var)
    assert isinstance(ResNet18(64, "frozen").bn1, FrozenBatchNorm2d)


def test_pretrained_weights_of_wrong_width_are_refused(tmp_path):
    """A narrow backbone cannot take full-width weights: ConfigError names the shapes."""
    torch.save(ResNet18(64, "batch").state_dict(), tmp_path / "w.pth")
    with pytest.raises(ConfigError, match="shape differs"):
        load_pretrained(ResNet18(16, "batch"), tmp_path / "w.pth")
    with pytest.raises(ConfigError, match="does not exist"):
        load_pretrained(ResNet18(16, "batch"), tmp_path / "missing.pth")


def test_frozen_batchnorm_matches_eval_batchnorm():
    """FrozenBatchNorm2d computes what BatchNorm2d computes in eval mode, and has no parameters."""
    torch.manual_seed(2)
    bn = torch.nn.BatchNorm2d(4).eval()
    bn.running_mean.uniform_(-1, 1), bn.running_var.uniform_(0.5, 2), bn.weight.data.uniform_(0.5, 2)
    frozen = FrozenBatchNorm2d(4)
    frozen.load_state_dict(bn.state_dict())
    x = torch.randn(2, 4, 5, 5)
    assert torch.allclose(frozen(x), bn(x), atol=1e-5)
    assert list(frozen.parameters()) == []


def test_sinusoidal_embeddings_shapes_and_distinct_positions():
    """1D and 2D embeddings have the documented shapes and no two positions coincide."""
    assert sinusoidal_1d(10, 8).shape == (10, 8)
    pos = sinusoidal_2d(3, 4, 16)
    assert pos.shape == (12, 16)
    assert torch.cdist(pos, pos).add(torch.eye(12) * 10).min() > 1e-3


def test_inference_graph_exports_to_onnx_opset17_and_matches(tmp_path):
    """The inference path traces to ONNX opset 17 and onnxruntime reproduces PyTorch (dynamic batch)."""
    import numpy as np
    import onnxruntime as ort

    model, cfg = _model()
    x = _inputs(cfg, b=2)
    path = tmp_path / "m.onnx"
    torch.onnx.export(model, x, str(path), opset_version=17, dynamo=False, input_names=["state", "top", "tactile"],
                      output_names=["actions", "completion"],
                      dynamic_axes={n: {0: "B"} for n in ("state", "top", "tactile", "actions", "completion")})
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x3 = _inputs(cfg, b=3, seed=1)
    actions, completion = sess.run(None, {"state": x3[0].numpy(), "top": x3[1].numpy(), "tactile": x3[2].numpy()})
    with torch.no_grad():
        ref_a, ref_c = model(*x3)
    assert np.abs(actions - ref_a.numpy()).max() < 1e-4
    assert np.abs(completion - ref_c.numpy()).max() < 1e-5


def test_small_preset_inference_graph_fits_20_mb():
    """The small preset's inference weights (everything but the training-only CVAE encoder) are <= 20 MB fp32."""
    from vitac.train.configuration import preset

    model = ViTacACT(preset("small").policy)
    inference = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("vae_"))
    buffers = sum(b.numel() for n, b in model.named_buffers() if not n.startswith("vae_"))
    assert (inference + buffers) * 4 <= 20e6
