"""The raw-units inference module that is exported: preprocessing and normalisation in the graph.

:class:`InferenceWrapper` wraps a trained ``ViTacACT`` for inference only (CVAE encoder
removed, style variable ``z = 0``; paper section IV-C, ACT) and moves every numeric step of
the ONNX contract inside the graph (DESIGN.md "The ONNX contract"):

- images: RGB uint8 ``(B, H, W, 3)`` -> float, ``/255``, ImageNet ``(x - mean) / std``,
  NHWC -> NCHW. The scale and normalisation fold into one per-channel multiply-add
  ``x · 1/(255·std) + (-mean/std)``, applied before the transpose.
- state: raw units ``(B, 16)`` -> ``(s - state_mean) / state_std``.
- actions: the network's normalised ``(B, k, 16)`` -> ``a · action_std + action_mean``.
- completion: ``(B, k)`` in [0, 1] as the head predicts it (eq. 10); zeros when the
  policy was trained without the completion head (Table I "w/o Task Loss").

The normalisation constants are float32 buffers; :data:`NORMALISATION_SCOPE` names the
module scope the fp16 converter keeps in float32.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from vitac.train.normalisation import IMAGENET_MEAN, IMAGENET_STD  # the constants training used

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "NORMALISATION_SCOPE", "ImageInput", "InferenceWrapper"]

#: Attribute names of the submodules that hold input/output normalisation (kept float32 in fp16).
NORMALISATION_SCOPE = ("top_input", "tactile_input", "state_input", "action_output")


def _f32(x: Any) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32).reshape(-1))


class ImageInput(nn.Module):
    """RGB uint8 ``(B, H, W, 3)`` -> ImageNet-normalised float32 ``(B, 3, H, W)``."""

    def __init__(self) -> None:
        super().__init__()
        std = np.asarray(IMAGENET_STD, dtype=np.float64)
        mean = np.asarray(IMAGENET_MEAN, dtype=np.float64)
        self.register_buffer("scale", _f32(1.0 / (255.0 * std)))
        self.register_buffer("bias", _f32(-mean / std))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.to(torch.float32) * self.scale + self.bias  # (B, H, W, 3)
        return x.permute(0, 3, 1, 2)  # (B, 3, H, W)


class _Normalise(nn.Module):
    """``(x - mean) / std`` over the last axis."""

    def __init__(self, mean: Any, std: Any) -> None:
        super().__init__()
        self.register_buffer("mean", _f32(mean))
        self.register_buffer("inv_std", _f32(1.0 / np.asarray(std, dtype=np.float64)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) * self.inv_std


class _Denormalise(nn.Module):
    """``x · std + mean`` over the last axis."""

    def __init__(self, mean: Any, std: Any) -> None:
        super().__init__()
        self.register_buffer("mean", _f32(mean))
        self.register_buffer("std", _f32(std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean


class InferenceWrapper(nn.Module):
    """``(state, top, tactile)`` in raw units -> ``(actions, completion)`` in raw units.

    Args:
        model: a ``ViTacACT``; called in inference mode (no ``actions``, so ``z = 0`` and
            the CVAE encoder is not traced) as ``model(state_norm (B, 16), top (B, 3, H, W),
            tactile (B, 3, H, W))`` returning ``(actions_hat_norm (B, k, 16), completion_hat
            (B, k) or None)``.
        stats: ``state_mean``, ``state_std``, ``action_mean``, ``action_std`` (16,) raw units.
    """

    def __init__(self, model: nn.Module, stats: dict[str, Any]) -> None:
        super().__init__()
        self.model = model.eval()
        self.top_input = ImageInput()
        self.tactile_input = ImageInput()
        self.state_input = _Normalise(stats["state_mean"], stats["state_std"])
        self.action_output = _Denormalise(stats["action_mean"], stats["action_std"])

    def forward_normalised(self, state: torch.Tensor, top: torch.Tensor,
                           tactile: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actions_hat_norm (B, k, 16), completion_hat (B, k))`` from raw inputs (for verification)."""
        actions_norm, completion = self.model(self.state_input(state), self.top_input(top),
                                              self.tactile_input(tactile))
        if completion is None:
            completion = torch.zeros(actions_norm.shape[:2], dtype=actions_norm.dtype, device=actions_norm.device)
        return actions_norm, completion

    def forward(self, state: torch.Tensor, top: torch.Tensor,
                tactile: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``actions`` (B, k, 16) raw units and ``completion`` (B, k).

        Args:
            state: float32 (B, 16) raw units.
            top: uint8 (B, H, W, 3) RGB, preprocessed.
            tactile: uint8 (B, H, W, 3) RGB, preprocessed.
        """
        actions_norm, completion = self.forward_normalised(state, top, tactile)
        return self.action_output(actions_norm), completion
