"""ResNet18 feature extractor with torchvision-compatible parameter names, and FrozenBatchNorm2d.

torchvision is not a dependency (DESIGN.md "Layout"), so the network is defined here with
the same module names (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer1.0.downsample.0``,
...) so that a torchvision ImageNet ``state_dict`` saved to a local file loads by name
(:func:`load_pretrained`). Only the trunk up to ``layer4`` is built (ACT uses the layer-4
feature map; ``fc`` is dropped). ``width`` scales every stage (64 = torchvision).
"""
from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn

from vitac.runtime.errors import ConfigError

__all__ = ["FrozenBatchNorm2d", "ResNet18", "load_pretrained"]

log = logging.getLogger(__name__)


class FrozenBatchNorm2d(nn.Module):
    """BatchNorm2d with fixed statistics and affine parameters (buffers, not parameters), as DETR/ACT.

    ``y = (x - running_mean) / sqrt(running_var + eps) * weight + bias``, folded into one
    scale and shift. ``num_batches_tracked`` of a torchvision state dict is ignored.
    """

    def __init__(self, num_features: int, eps: float = 1e-5):
        super().__init__()
        self.eps = eps
        self.register_buffer("weight", torch.ones(num_features))
        self.register_buffer("bias", torch.zeros(num_features))
        self.register_buffer("running_mean", torch.zeros(num_features))
        self.register_buffer("running_var", torch.ones(num_features))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001
        state_dict.pop(prefix + "num_batches_tracked", None)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = self.weight * (self.running_var + self.eps).rsqrt()
        shift = self.bias - self.running_mean * scale
        return x * scale.view(1, -1, 1, 1).to(x.dtype) + shift.view(1, -1, 1, 1).to(x.dtype)


def _norm(kind: str, channels: int) -> nn.Module:
    return FrozenBatchNorm2d(channels) if kind == "frozen" else nn.BatchNorm2d(channels)


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock (two 3×3 convolutions and a shortcut)."""

    def __init__(self, in_ch: int, out_ch: int, stride: int, norm: str):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.bn1 = _norm(norm, out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.bn2 = _norm(norm, out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), _norm(norm, out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet18 trunk: ``(B, 3, H, W)`` ImageNet-normalised -> layer-4 features ``(B, 8·width, H/32, W/32)``.

    Args:
        width: stem channels (64 = torchvision ResNet18); stages have 1, 2, 4, 8 × width.
        norm: ``frozen`` (FrozenBatchNorm2d, ACT) or ``batch`` (trainable BatchNorm2d).
    """

    def __init__(self, width: int = 64, norm: str = "frozen"):
        super().__init__()
        self.width = width
        self.out_channels = 8 * width
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = _norm(norm, width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        chans = [width, 2 * width, 4 * width, 8 * width]
        in_ch = width
        for i, ch in enumerate(chans):
            stride = 1 if i == 0 else 2
            blocks = nn.Sequential(BasicBlock(in_ch, ch, stride, norm), BasicBlock(ch, ch, 1, norm))
            setattr(self, f"layer{i + 1}", blocks)
            in_ch = ch
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def load_pretrained(model: ResNet18, path: str | Path) -> None:
    """Load a torchvision ResNet18 ``state_dict`` from a local ``.pth``/``.pt`` or ``.safetensors`` file.

    ``fc.*`` and ``num_batches_tracked`` entries are ignored; every trunk tensor must be
    present with the right shape (so only ``width = 64`` can take ImageNet weights).

    Raises:
        ConfigError: the file is missing or does not hold a matching ResNet18.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError("pretrained_backbone", str(path), "file does not exist")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    else:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
            state = state["state_dict"]
    if not isinstance(state, dict):
        raise ConfigError("pretrained_backbone", str(path), "expected a state_dict (name -> tensor)")
    state = {k.removeprefix("module."): v for k, v in state.items()
             if not k.startswith("fc.") and not k.endswith("num_batches_tracked")}
    own = {k: v for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")}
    missing = sorted(set(own) - set(state))
    shape = sorted(k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape))
    if missing or shape:
        detail = (f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}; " if missing else "") + (
            f"shape differs for {shape[:5]} (backbone_width {model.width}; ImageNet weights need 64)" if shape else "")
        raise ConfigError("pretrained_backbone", str(path), f"not a matching ResNet18 state_dict: {detail}")
    own_keys = set(own)
    model.load_state_dict({k: v for k, v in state.items() if k in own_keys}, strict=False)
    log.info("loaded ImageNet backbone weights from %s", path)
