"""Image batch preparation: jitter keeps [0, 1] and really changes images; normalisation; layout."""
from __future__ import annotations

import torch

from vitac.train.augment import color_jitter, imagenet_normalise, prepare_images
from vitac.train.configuration import AugmentConfig
from vitac.train.normalisation import IMAGENET_MEAN, IMAGENET_STD


def test_jitter_stays_in_unit_range_and_varies_per_sample():
    """Jittered pixels stay in [0, 1]; two samples of the same image get different factors."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 3, 8, 8, generator=g).expand(2, 3, 8, 8).clone()
    y = color_jitter(x, AugmentConfig(), generator=g)
    assert y.min() >= 0 and y.max() <= 1
    assert not torch.allclose(y[0], y[1])
    assert not torch.allclose(y, x)


def test_zero_jitter_is_identity():
    """All half-widths 0 -> the image is unchanged."""
    x = torch.rand(2, 3, 4, 4)
    assert torch.equal(color_jitter(x, AugmentConfig(brightness=0, contrast=0, gamma=0)), x)


def test_prepare_images_scales_normalises_and_is_channels_last():
    """uint8 HWC -> float NCHW ImageNet-normalised, channels-last memory."""
    img = torch.full((2, 4, 5, 3), 255, dtype=torch.uint8)
    x = prepare_images(img, torch.device("cpu"), None, channels_last=True)
    assert x.shape == (2, 3, 4, 5) and x.dtype == torch.float32
    assert x.is_contiguous(memory_format=torch.channels_last)
    for c in range(3):
        assert torch.allclose(x[:, c], torch.tensor((1 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]))
    z = imagenet_normalise(torch.zeros(1, 3, 1, 1))
    assert torch.allclose(z.flatten(), -torch.tensor(IMAGENET_MEAN) / torch.tensor(IMAGENET_STD))
