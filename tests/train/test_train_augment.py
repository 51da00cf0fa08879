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


def test_channel_permutation_reorders_channels_of_some_samples_only():
    """p=1: every sample gets a non-identity order of the same three planes; p=0: unchanged."""
    from vitac.train.augment import permute_channels
    g = torch.Generator().manual_seed(1)
    x = torch.stack([torch.full((4, 4), v) for v in (0.1, 0.5, 0.9)]).expand(64, 3, 4, 4).clone()
    y = permute_channels(x, 1.0, generator=g)
    assert torch.equal(torch.sort(y[:, :, 0, 0], dim=1).values, torch.sort(x[:, :, 0, 0], dim=1).values)
    assert not (y[:, :, 0, 0] == x[:, :, 0, 0]).all(dim=1).any()
    assert len({tuple(r.tolist()) for r in y[:, :, 0, 0]}) == 5
    assert torch.equal(permute_channels(x, 0.0, generator=g), x)
    half = permute_channels(x, 0.5, generator=g)
    kept = (half[:, :, 0, 0] == x[:, :, 0, 0]).all(dim=1).sum().item()
    assert 16 <= kept <= 48


def test_small_preset_permutes_top_camera_only():
    """The sim preset permutes colours of the top camera; the paper preset does not."""
    from vitac.train.configuration import preset
    small, paper = preset("small"), preset("paper")
    assert small.data.augment.channel_permutation == 0.5 and small.data.augment.permute_cameras == ("top",)
    assert paper.data.augment.channel_permutation == 0.0
