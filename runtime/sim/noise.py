"""Cheap deterministic image noise for the simulator's renders: a seeded bank of noise frames.

Drawing Gaussian noise for every pixel of every 480x480 frame would cost more than the
render itself, so each camera draws ``bank_size`` frames of noise once (from the episode
seed) and each rendered frame adds one of them, chosen by a hash of (seed, frame key,
camera): the same seed and sim step always give the same image, whatever the call order.
"""
from __future__ import annotations

import functools

import cv2
import numpy as np

__all__ = ["NoiseBank", "mix_key"]

_MASK = (1 << 64) - 1


def mix_key(*values: int) -> int:
    """A 64-bit hash of integers (splitmix64 chain), for deterministic per-frame choices."""
    x = 0x9E3779B97F4A7C15
    for v in values:
        x = (x ^ (int(v) & _MASK)) & _MASK
        x = (x + 0x9E3779B97F4A7C15) & _MASK
        z = x
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
        x = z ^ (z >> 31)
    return x


class NoiseBank:
    """``bank_size`` frames of zero-mean Gaussian pixel noise of std ``std`` [grey levels].

    Args:
        shape: image shape ``(H, W, 3)``.
        std: noise standard deviation [grey levels]; 0 disables noise.
        bank_size: number of pre-drawn frames.
        seed: seed of the bank.
    """

    def __init__(self, shape: tuple[int, int, int], std: float, bank_size: int, seed: int):
        self.std = float(std)
        self._pos: list[np.ndarray] = []
        self._neg: list[np.ndarray] = []
        if self.std <= 0:
            return
        rng = np.random.default_rng(seed)
        for _ in range(bank_size):
            n = np.rint(rng.normal(0.0, self.std, shape)).astype(np.int16)
            self._pos.append(np.clip(n, 0, 255).astype(np.uint8))
            self._neg.append(np.clip(-n, 0, 255).astype(np.uint8))

    @staticmethod
    @functools.lru_cache(maxsize=8)
    def shared(shape: tuple[int, int, int], std: float, bank_size: int, seed: int) -> "NoiseBank":
        """A cached bank (read-only arrays), shared by every renderer with the same arguments."""
        bank = NoiseBank(tuple(shape), std, bank_size, seed)
        for a in bank._pos + bank._neg:
            a.setflags(write=False)
        return bank

    def noisy_copies(self, image: np.ndarray) -> list[np.ndarray]:
        """``image`` with each noise frame applied (read-only): a bank of noisy versions of a
        static background, so a frame costs no noise pass at all."""
        if not self._pos:
            out = image.copy()
            out.setflags(write=False)
            return [out]
        out = []
        for k in range(len(self._pos)):
            a = cv2.subtract(cv2.add(image, self._pos[k]), self._neg[k])
            a.setflags(write=False)
            out.append(a)
        return out

    def apply(self, image: np.ndarray, key: int) -> np.ndarray:
        """``image`` (uint8, the bank's shape) plus the noise frame picked by ``key`` (saturating)."""
        if not self._pos:
            return image
        k = key % len(self._pos)
        return cv2.subtract(cv2.add(image, self._pos[k]), self._neg[k])
