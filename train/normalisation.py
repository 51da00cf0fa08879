"""Mean/std normalisation of the 16-element state and action vectors, and ImageNet image constants.

``x_norm = (x - mean) / std`` per element, statistics from the *training* episodes only,
saved in the checkpoint (and from there in the ONNX graph). Two rules:

- ``std`` is floored at ``std_floor`` (default 1e-2) per element, so an element that
  barely moves in the demonstrations (a gripper held closed) is not blown up by noise.
- quaternion elements (``qw qx qy qz`` of both arms in the cartesian space) are kept as
  is (mean 0, std 1): they already lie in [-1, 1], and a per-element shift/scale would
  break the unit norm that downstream renormalisation relies on.

Completion is not normalised (it is in [0, 1]).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import numpy as np

from vitac.runtime.errors import ConfigError, InputError, describe_array

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "NormalisationStats", "QUATERNION_SLICES"]

#: RGB mean and std of ImageNet, for images scaled to [0, 1] (torchvision's constants).
IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)

#: index ranges of the two quaternions in a cartesian 16-vector.
QUATERNION_SLICES: tuple[slice, slice] = (slice(3, 7), slice(10, 14))


def _moments(arrays: Iterable[np.ndarray], name: str) -> tuple[np.ndarray, np.ndarray]:
    total, total_sq, count = None, None, 0
    for a in arrays:
        a = np.asarray(a, dtype=np.float64)
        if a.ndim != 2 or not np.all(np.isfinite(a)):
            raise InputError(name, "finite (T, D) arrays", describe_array(a))
        total = a.sum(0) if total is None else total + a.sum(0)
        total_sq = (a ** 2).sum(0) if total_sq is None else total_sq + (a ** 2).sum(0)
        count += a.shape[0]
    if count == 0:
        raise InputError(name, "at least one frame", "none")
    mean = total / count
    var = np.maximum(total_sq / count - mean ** 2, 0.0)
    return mean, np.sqrt(var)


@dataclasses.dataclass(frozen=True)
class NormalisationStats:
    """Per-element mean and std [raw units] of the state and the action, each (16,) float32."""

    state_mean: np.ndarray
    state_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray
    state_space: str = "cartesian"
    std_floor: float = 1e-2

    @classmethod
    def from_arrays(cls, states: Iterable[np.ndarray], actions: Iterable[np.ndarray],
                    state_space: str = "cartesian", std_floor: float = 1e-2) -> "NormalisationStats":
        """Statistics over all frames of the given (training) episodes, each ``(T, 16)``."""
        sm, ss = _moments(states, "states")
        am, as_ = _moments(actions, "actions")
        ss, as_ = np.maximum(ss, std_floor), np.maximum(as_, std_floor)
        if state_space == "cartesian":
            for sl in QUATERNION_SLICES:
                for m, s in ((sm, ss), (am, as_)):
                    if m.shape[0] >= sl.stop:
                        m[sl], s[sl] = 0.0, 1.0
        f = np.float32
        return cls(sm.astype(f), ss.astype(f), am.astype(f), as_.astype(f), state_space, float(std_floor))

    def normalise_state(self, state: np.ndarray) -> np.ndarray:
        return ((np.asarray(state, np.float32) - self.state_mean) / self.state_std).astype(np.float32)

    def normalise_action(self, action: np.ndarray) -> np.ndarray:
        return ((np.asarray(action, np.float32) - self.action_mean) / self.action_std).astype(np.float32)

    def denormalise_action(self, action_norm: np.ndarray) -> np.ndarray:
        return (np.asarray(action_norm, np.float32) * self.action_std + self.action_mean).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (lists of floats)."""
        return {"state_mean": self.state_mean.tolist(), "state_std": self.state_std.tolist(),
                "action_mean": self.action_mean.tolist(), "action_std": self.action_std.tolist(),
                "state_space": self.state_space, "std_floor": self.std_floor}

    @classmethod
    def from_dict(cls, data: dict[str, Any], file: str | None = None) -> "NormalisationStats":
        """Inverse of :meth:`to_dict`.

        Raises:
            ConfigError: a key is missing or an array is not finite 1-D of matching length.
        """
        arrays = {}
        for key in ("state_mean", "state_std", "action_mean", "action_std"):
            if key not in data:
                raise ConfigError(f"stats.{key}", None, "missing", file)
            a = np.asarray(data[key], dtype=np.float32)
            if a.ndim != 1 or not np.all(np.isfinite(a)) or (key.endswith("std") and np.any(a <= 0)):
                raise ConfigError(f"stats.{key}", data[key], "expected a finite 1-D list (std > 0)", file)
            arrays[key] = a
        if arrays["state_mean"].shape != arrays["state_std"].shape or \
                arrays["action_mean"].shape != arrays["action_std"].shape:
            raise ConfigError("stats", "shapes", "mean and std lengths differ", file)
        return cls(**arrays, state_space=str(data.get("state_space", "cartesian")),
                   std_floor=float(data.get("std_floor", 1e-2)))
