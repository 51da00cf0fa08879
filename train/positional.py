"""Fixed sinusoidal position embeddings: 1D for token sequences, 2D for feature maps (DETR/ACT).

Both are pure functions of the shape, so under ONNX export (static shapes) they fold into
constants.
"""
from __future__ import annotations

import math

import torch

__all__ = ["sinusoidal_1d", "sinusoidal_2d"]


def sinusoidal_1d(length: int, dim: int, device: torch.device | None = None) -> torch.Tensor:
    """``(length, dim)`` embedding: ``PE[p, 2i] = sin(p / 10000^(2i/dim))``, ``PE[p, 2i+1] = cos(...)``."""
    pos = torch.arange(length, dtype=torch.float32, device=device).unsqueeze(1)
    i = torch.arange(0, dim, 2, dtype=torch.float32, device=device)
    freq = torch.exp(-math.log(10000.0) * i / dim)
    pe = torch.zeros(length, dim, device=device)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq)[:, : dim // 2]
    return pe


def sinusoidal_2d(height: int, width: int, dim: int, device: torch.device | None = None,
                  temperature: float = 10000.0) -> torch.Tensor:
    """``(height·width, dim)`` embedding of a feature map, row-major (DETR's normalised sine).

    Half of ``dim`` encodes the row ``y``, half the column ``x``, each scaled to
    ``[0, 2π]`` as DETR (``normalize=True``): ``[sin/cos(y·ω_i) | sin/cos(x·ω_i)]``.
    """
    if dim % 4:
        raise ValueError(f"2D sinusoidal embedding needs dim divisible by 4, got {dim}")
    half = dim // 2
    eps, scale = 1e-6, 2 * math.pi
    y = (torch.arange(1, height + 1, dtype=torch.float32, device=device) / (height + eps) * scale)
    x = (torch.arange(1, width + 1, dtype=torch.float32, device=device) / (width + eps) * scale)
    i = torch.arange(half, dtype=torch.float32, device=device)
    freq = temperature ** (2 * torch.div(i, 2, rounding_mode="floor") / half)
    py = y[:, None] / freq  # (H, half)
    px = x[:, None] / freq  # (W, half)
    py = torch.stack((py[:, 0::2].sin(), py[:, 1::2].cos()), dim=2).flatten(1)
    px = torch.stack((px[:, 0::2].sin(), px[:, 1::2].cos()), dim=2).flatten(1)
    pos = torch.cat((py[:, None, :].expand(height, width, half), px[None, :, :].expand(height, width, half)), dim=2)
    return pos.reshape(height * width, dim)
