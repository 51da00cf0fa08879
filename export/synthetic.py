"""Small synthetic episode files for the inference bench and the export tests.

Real episode files (the simulator's or the robot's) are what ``vitac export --data`` should
be given; these exist so that the bench and the tests exercise the *episode-file* path of
verification and int8 calibration without a dataset: a dark pad with a bright cable seen
from the top camera, a gel image with an elongated imprint that drifts across the pad, and a
smooth cartesian trajectory (unit quaternions on ``qw >= 0``). Written with the runtime's
:class:`~vitac.runtime.episode.EpisodeWriter`, so they are ordinary episode files.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

__all__ = ["write_synthetic_episodes"]


def _top_image(rng: np.random.Generator, size: tuple[int, int], t: float) -> np.ndarray:
    w, h = size
    img = np.full((h, w, 3), 18, np.uint8)
    img += rng.integers(0, 6, (h, w, 1), dtype=np.uint8)
    p0 = (int(0.2 * w), int(0.5 * h))
    p1 = (int((0.3 + 0.5 * t) * w), int((0.45 + 0.1 * np.sin(3 * t)) * h))
    cv2.line(img, p0, p1, (200, 180, 150), max(1, w // 60))
    cv2.circle(img, p1, max(2, w // 25), (120, 120, 130), -1)
    return img


def _tactile_image(rng: np.random.Generator, size: tuple[int, int], t: float) -> np.ndarray:
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    base = 90 + 30 * (xx / w) + 20 * (yy / h)
    img = np.stack([base, base * 0.9 + 10, base * 1.1], -1)
    cu, cv_ = w * (0.5 + 0.15 * np.sin(2 * t)), h * (0.5 + 0.1 * np.cos(3 * t))
    d = ((xx - cu) / (0.35 * w)) ** 2 + ((yy - cv_) / (0.08 * h)) ** 2
    img += 90 * np.exp(-d)[..., None] * (1 + 0.3 * np.sin(xx / 3.0))[..., None]
    img += rng.normal(0, 3, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_synthetic_episodes(directory: str | Path, n_episodes: int = 3, n_frames: int = 12,
                             top_size: tuple[int, int] = (96, 96), tactile_size: tuple[int, int] = (96, 96),
                             seed: int = 0) -> list[Path]:
    """Write ``n_episodes`` synthetic cartesian episodes of ``n_frames`` frames each.

    Args:
        directory: where the ``.hdf5`` files go (created).
        top_size, tactile_size: image ``(width, height)`` [px].
        seed: fixes images and trajectories.

    Returns:
        The written paths.
    """
    from vitac.runtime.episode import EpisodeMeta, EpisodeWriter

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths = []
    for e in range(n_episodes):
        meta = EpisodeMeta(sim=True, object="synthetic", object_kind="1d", notes="synthetic (vitac.export.synthetic)")
        path = directory / f"synthetic_{e:03d}.hdf5"
        with EpisodeWriter(path, meta, top="png", tactile="png", overwrite=True) as writer:
            phase = rng.uniform(0, 1)
            for i in range(n_frames):
                t = phase + i / max(n_frames - 1, 1)
                left = [0.35, 0.15, 0.12, 1.0, 0.0, 0.0, 0.0]
                ang = 0.2 * np.sin(t)
                right = [0.35 + 0.1 * t, -0.15 - 0.05 * t, 0.12 + 0.01 * np.sin(5 * t),
                         np.cos(ang / 2), 0.0, 0.0, np.sin(ang / 2)]
                ee = np.asarray(left + right, np.float64)
                gripper = np.array([0.0, 0.004 + 0.001 * np.sin(t)])
                qpos = np.concatenate([ee, gripper])
                action = qpos.copy()
                action[[0, 1, 2, 7, 8, 9]] += 0.002  # the next position, 2 mm ahead
                writer.append(top=_top_image(rng, top_size, t), tactile=_tactile_image(rng, tactile_size, t),
                              ee_pose=ee, joint_positions=np.zeros(14), gripper=gripper, qpos=qpos, action=action)
        paths.append(path)
    return paths
