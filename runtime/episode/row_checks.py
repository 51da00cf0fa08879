"""The checks of one appended episode row: images, fixed vectors, and the free ``sim``/``predictions`` groups.

:class:`~vitac.runtime.episode.writer.EpisodeWriter` calls these before anything is buffered,
so a bad row is refused whole with the field, the expected and the actual named
(:class:`~vitac.runtime.errors.InputError`), and nothing half-written is left behind.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from vitac.runtime.episode.schema import QUAT_OFFSETS
from vitac.runtime.errors import InputError, describe_array

__all__ = ["check_frame_image", "check_frame_vector", "check_free_group"]


def check_frame_image(camera: str, image: Any, expected_hw: tuple[int, int] | None) -> np.ndarray:
    """An RGB uint8 (H, W, 3) frame of ``camera``, of the camera's constant size when one is known."""
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise InputError(camera, "RGB uint8 (H, W, 3)", describe_array(a))
    if expected_hw is not None and expected_hw != a.shape[:2]:
        raise InputError(camera, f"uint8 {expected_hw + (3,)} (constant size per camera)", describe_array(a))
    return a


def check_frame_vector(name: str, value: Any, shape: tuple[int, ...], quaternions: bool) -> np.ndarray:
    """A finite float vector of ``shape``; with ``quaternions`` its unit quaternions put on ``qw >= 0``."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(name, f"float array {shape}", type(value).__name__) from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise InputError(name, f"finite float {shape}", describe_array(a)
                         + ("" if a.shape != shape else " with non-finite values"))
    if quaternions:
        for off in QUAT_OFFSETS:
            q = a[off:off + 4]
            norm = float(np.linalg.norm(q))
            if abs(norm - 1.0) > 1e-3:
                raise InputError(f"{name}[{off}:{off + 4}]", "a unit quaternion (qw, qx, qy, qz)", f"norm {norm:.6f}")
            if q[0] < 0:
                a[off:off + 4] = -q
    return a


def check_free_group(group: str, data: dict | None, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """A ``sim``/``predictions`` dict as dataset path -> float array, each of the shape it first had."""
    out: dict[str, np.ndarray] = {}
    if data is None:
        return out
    if not isinstance(data, dict):
        raise InputError(group, "dict[str, float | array]", type(data).__name__)
    for key, value in data.items():
        if not isinstance(key, str) or not key or "/" in key or key.startswith("."):
            raise InputError(f"{group} key", "a non-empty name without '/'", repr(key))
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{group}.{key}", "a number or numeric array", type(value).__name__) from None
        ds_path = f"{group}/{key}"
        shape = shapes.get(ds_path)
        if shape is not None and a.shape != shape:
            raise InputError(f"{group}.{key}", f"float {shape} (as on the first frame that gave it)", describe_array(a))
        out[ds_path] = a
    return out
