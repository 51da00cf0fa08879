"""Model inputs for verification, calibration and benchmarks: episode frames and random inputs.

Episode frames go through the checkpoint's own preprocessing (the runtime's
``ImagePreprocessing``, no train/serve skew), so verification and int8 calibration see what
the robot will feed. Random inputs are states drawn around the training statistics
(``mean + std · N(0, 1)``, raw units) and uniform uint8 images.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vitac.export.verify import Sample
from vitac.runtime.errors import ConfigError

__all__ = ["random_samples", "episode_frames", "episode_samples", "split_frames"]


def random_samples(n_batches: int, batch: int, image_shapes: dict[str, tuple[int, int, int]],
                   stats: dict[str, np.ndarray], seed: int = 0) -> list[Sample]:
    """``n_batches`` batches of ``batch`` random inputs (fixed ``seed``)."""
    rng = np.random.default_rng(seed)
    mean = np.asarray(stats["state_mean"], np.float32)
    std = np.asarray(stats["state_std"], np.float32)
    out = []
    for _ in range(n_batches):
        state = (mean + std * rng.standard_normal((batch, mean.size))).astype(np.float32)
        imgs = {c: rng.integers(0, 256, (batch, *image_shapes[c]), dtype=np.uint8) for c in ("top", "tactile")}
        out.append(Sample("random", state, imgs["top"], imgs["tactile"]))
    return out


def episode_frames(data_dir: str | Path, preprocessing: dict[str, dict[str, Any]], n_frames: int,
                   seed: int = 0) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """``n_frames`` frames spread over the episodes of ``data_dir``, preprocessed.

    Frames are taken round-robin over the episodes (sorted by name), at evenly spaced
    indices with a seeded jitter, so they cover starts, middles and ends of traces.

    Returns:
        ``(episode name, state (16,) float32 raw, top uint8 (H, W, 3), tactile uint8 (H, W, 3))``.

    Raises:
        ConfigError: no episode files in ``data_dir``.
        EpisodeError: an unreadable episode.
    """
    from vitac.runtime.episode import Episode, list_episodes
    from vitac.runtime.preprocessing import ImagePreprocessing

    paths = list_episodes(data_dir)
    if not paths:
        raise ConfigError("data", str(data_dir), "no episode files (*.hdf5) to take verification frames from")
    pre = {c: ImagePreprocessing.model_validate(preprocessing[c]) for c in ("top", "tactile")}
    rng = np.random.default_rng(seed)
    per_episode = [n_frames // len(paths) + (1 if i < n_frames % len(paths) else 0) for i in range(len(paths))]
    out = []
    for path, n in zip(paths, per_episode):
        if n == 0:
            continue
        with Episode.open(path) as ep:
            t = len(ep)
            base = np.linspace(0, t - 1, n)
            jitter = rng.uniform(-0.5, 0.5, n) * (t / max(n, 1))
            for i in np.clip(np.round(base + jitter), 0, t - 1).astype(int):
                out.append((path.name, np.asarray(ep.qpos[i], np.float32),
                            *(pre[cam].episode_image(lambda j, cam=cam: ep.image(cam, j), int(i))
                              for cam in ("top", "tactile"))))
    return out


def split_frames(frames: Sequence[tuple], holdout: float = 0.34) -> tuple[list[tuple], list[tuple]]:
    """``(calibration, held_out)``: by episode when there are several, else by frame."""
    names = sorted({f[0] for f in frames})
    if len(names) >= 2:
        n_hold = max(1, int(round(len(names) * holdout)))
        held = set(names[-n_hold:])
        return [f for f in frames if f[0] not in held], [f for f in frames if f[0] in held]
    k = max(1, int(round(len(frames) * holdout)))
    return list(frames[:-k]), list(frames[-k:])


def episode_samples(frames: Sequence[tuple], batch: int = 1, source: str = "episodes") -> list[Sample]:
    """Group frames (from :func:`episode_frames`) into batches of ``batch``."""
    out = []
    for i in range(0, len(frames), batch):
        chunk = frames[i:i + batch]
        out.append(Sample(source, np.stack([f[1] for f in chunk]), np.stack([f[2] for f in chunk]),
                          np.stack([f[3] for f in chunk])))
    return out
