"""Feature statistics as LeRobot v3 stores them: per episode (episode metadata) and aggregated (``stats.json``).

The statistics of ``lerobot/datasets/compute_stats.py`` (lerobot 0.4.4): for a feature of
shape ``(n,)`` over ``T`` frames, per element ``min``, ``max``, ``mean``, ``std`` (population),
the quantiles ``q01 q10 q50 q90 q99`` and ``count = [T]``. For a camera, per channel over all
pixels of the frames, values scaled to [0, 1] (``/ 255``), each of shape ``(3, 1, 1)``.

Two choices of ours, both documented in docs/lerobot.md:

- quantiles are exact (``numpy.quantile``, linear interpolation) where LeRobot approximates
  them from a 5000-bin histogram; the two agree to within a bin width.
- NaN (``labels.contact_uv`` on frames without contact) is left out of every statistic, and
  ``count`` is then the number of finite rows, so the statistics stay finite JSON numbers.

Aggregation across episodes is ``aggregate_feature_stats``: min of mins, max of maxes, the
count-weighted mean, the pooled variance ``sum(c_i (s_i^2 + (m_i - m)^2)) / sum(c_i)``, and
count-weighted quantiles (LeRobot's approximation, kept so the numbers match).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from vitac.runtime.datasets.lerobot_schema import QUANTILES, STAT_KEYS

__all__ = ["feature_stats", "image_stats", "aggregate_stats", "to_json", "sample_frame_indices", "downsample"]

_QKEYS = STAT_KEYS[5:]


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of a ``(T,)`` or ``(T, n)`` feature over its frames; rows with a NaN are left out.

    Returns:
        stat name -> ``(n,)`` array (``(1,)`` for a ``(T,)`` feature); integer features keep
        integer ``min``/``max`` as LeRobot's do.
    """
    a = np.asarray(values)
    a = a.reshape(len(a), -1)
    if np.issubdtype(a.dtype, np.floating):
        a = a[np.all(np.isfinite(a), axis=1)]
    n = a.shape[0]
    if n == 0:
        zero = np.zeros(a.shape[1])
        return {**{k: zero for k in ("min", "max", "mean", "std")}, "count": np.array([0]),
                **{q: zero for q in _QKEYS}}
    x = a.astype(np.float64)
    out = {"min": a.min(axis=0), "max": a.max(axis=0), "mean": x.mean(axis=0), "std": x.std(axis=0),
           "count": np.array([n])}
    qs = np.quantile(x, QUANTILES, axis=0)
    out.update({q: qs[i] for i, q in enumerate(_QKEYS)})
    return out


def sample_frame_indices(n_frames: int) -> list[int]:
    """The frames LeRobot samples for image statistics (``sample_indices``/``estimate_num_samples``):
    ``max(min(100, T), min(int(T ** 0.75), 10000))`` evenly spaced frames."""
    if n_frames <= 0:
        return []
    k = max(min(100, n_frames), min(int(n_frames ** 0.75), 10_000))
    return np.round(np.linspace(0, n_frames - 1, k)).astype(int).tolist()


def downsample(image: np.ndarray) -> np.ndarray:
    """Every ``k``-th pixel, ``k = max(H, W) // 150``, of frames 300 px or larger (``auto_downsample_height_width``)."""
    h, w = image.shape[:2]
    if max(h, w) < 300:
        return image
    k = max(h, w) // 150
    return image[::k, ::k]


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics of RGB uint8 frames ``(T, H, W, 3)`` scaled to [0, 1], each ``(3, 1, 1)``.

    Pass the frames of :func:`sample_frame_indices`, each :func:`downsample`-d, as LeRobot does;
    ``count`` is the number of frames given.
    """
    f = np.asarray(frames)
    pixels = f.reshape(-1, 3).astype(np.float64) / 255.0
    st = feature_stats(pixels)
    return {k: (np.array([len(f)]) if k == "count" else v.reshape(3, 1, 1)) for k, v in st.items()}


def aggregate_stats(per_episode: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    """Dataset statistics from per-episode ones (module docstring); episodes with ``count == 0`` drop out."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for key in per_episode[0]:
        parts = [ep[key] for ep in per_episode if int(ep[key]["count"][0]) > 0] or [per_episode[0][key]]
        counts = np.array([float(p["count"][0]) for p in parts])
        total = counts.sum()
        w = counts / total if total > 0 else np.full(len(parts), 1.0 / len(parts))
        shape = (-1,) + (1,) * np.ndim(parts[0]["mean"])
        means = np.stack([np.asarray(p["mean"], float) for p in parts])
        mean = (means * w.reshape(shape)).sum(axis=0)
        var = ((np.stack([np.asarray(p["std"], float) ** 2 for p in parts]) + (means - mean) ** 2)
               * w.reshape(shape)).sum(axis=0)
        agg = {"min": np.min(np.stack([p["min"] for p in parts]), axis=0),
               "max": np.max(np.stack([p["max"] for p in parts]), axis=0),
               "mean": mean, "std": np.sqrt(var), "count": np.array([int(total)])}
        for q in _QKEYS:
            agg[q] = (np.stack([np.asarray(p[q], float) for p in parts]) * w.reshape(shape)).sum(axis=0)
        out[key] = agg
    return out


def to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    """Nested lists of Python numbers, in LeRobot's key order (``serialize_dict``)."""
    return {key: {s: np.asarray(st[s]).tolist() for s in STAT_KEYS} for key, st in stats.items()}
