"""Image batches for the network: uint8 → [0, 1], brightness/contrast/gamma jitter, ImageNet normalisation.

Jitter (paper V-A: "image brightness, contrast, and gamma are randomized"), per sample,
factors uniform in ``[1 - x, 1 + x]``, applied in this order to ``x ∈ [0, 1]``:

- brightness ``b``: ``x ← clip(b·x)``
- contrast ``c``: ``x ← clip(μ + c·(x − μ))``, ``μ`` the sample's mean grey level
- gamma ``γ``: ``x ← x^γ``

Which cameras are jittered is :class:`~vitac.train.configuration.AugmentConfig.cameras`
(both by default; the reasoning is there). :func:`permute_channels` swaps RGB channels of
a sample with probability ``channel_permutation`` (not in the paper; why is in
``AugmentConfig``). Validation and inference never augment.
"""
from __future__ import annotations

import torch

from vitac.train.configuration import AugmentConfig
from vitac.train.normalisation import IMAGENET_MEAN, IMAGENET_STD

__all__ = ["color_jitter", "imagenet_normalise", "permute_channels", "prepare_images"]

_GREY = (0.299, 0.587, 0.114)


def _uniform(n: int, half_width: float, generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    u = torch.rand(n, generator=generator, device="cpu").to(device)
    return (1.0 - half_width + 2.0 * half_width * u).view(n, 1, 1, 1)


def color_jitter(x: torch.Tensor, config: AugmentConfig, generator: torch.Generator | None = None) -> torch.Tensor:
    """Jitter ``x (B, 3, H, W)`` in [0, 1]; a new tensor, still in [0, 1]."""
    n = x.shape[0]
    if config.brightness > 0:
        x = (x * _uniform(n, config.brightness, generator, x.device)).clamp(0.0, 1.0)
    if config.contrast > 0:
        grey = torch.tensor(_GREY, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
        mean = (x * grey).sum(1, keepdim=True).mean((2, 3), keepdim=True)
        x = (mean + _uniform(n, config.contrast, generator, x.device) * (x - mean)).clamp(0.0, 1.0)
    if config.gamma > 0:
        x = x.clamp_min(1e-6).pow(_uniform(n, config.gamma, generator, x.device))
    return x


#: the five non-identity orders of (R, G, B)
_PERMUTATIONS = torch.tensor([[0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]])


def permute_channels(x: torch.Tensor, probability: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """With ``probability`` per sample, reorder the channels of ``x (B, 3, H, W)`` (a new tensor).

    The order is one of the five non-identity permutations of (R, G, B), uniformly.
    """
    if probability <= 0.0:
        return x
    n = x.shape[0]
    apply = torch.rand(n, generator=generator) < probability
    choice = torch.randint(len(_PERMUTATIONS), (n,), generator=generator)
    order = torch.where(apply[:, None], _PERMUTATIONS[choice], torch.arange(3).expand(n, 3)).to(x.device)
    return torch.gather(x, 1, order.view(n, 3, 1, 1).expand_as(x))


def imagenet_normalise(x: torch.Tensor) -> torch.Tensor:
    """``(x - mean) / std`` per RGB channel, ``x (B, 3, H, W)`` in [0, 1]."""
    mean = torch.tensor(IMAGENET_MEAN, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


def prepare_images(images_hwc: torch.Tensor, device: torch.device, augment: AugmentConfig | None,
                   channels_last: bool = True, generator: torch.Generator | None = None,
                   channel_permutation: float = 0.0) -> torch.Tensor:
    """uint8 ``(B, H, W, 3)`` → float32 ``(B, 3, H, W)`` ImageNet-normalised, jittered if ``augment``,
    channels permuted with probability ``channel_permutation`` per sample.

    The permute of an HWC batch is already channels-last in memory; ``channels_last=False``
    makes it contiguous NCHW instead.
    """
    x = images_hwc.to(device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255.0)
    if augment is not None:
        x = color_jitter(x, augment, generator)
    x = permute_channels(x, channel_permutation, generator)
    x = imagenet_normalise(x)
    return x.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)
