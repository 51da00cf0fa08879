"""Which episode-file field becomes which LeRobot feature, both ways: one table for export and import.

| episode file (runtime/episode/schema.py) | LeRobot feature | dtype, shape |
|---|---|---|
| ``/observations/qpos`` | ``observation.state`` | float32 (16,), names of the state space |
| ``/action`` | ``action`` | float32 (16,) |
| ``/observations/images/top`` | ``observation.images.top`` | video (H, W, 3) |
| ``/observations/images/tactile`` | ``observation.images.tactile`` | video (H, W, 3) |
| ``/observations/ee_pose`` | ``observation.ee_pose`` | float64 (14,) [m, ``qw qx qy qz``] |
| ``/observations/joint_positions`` | ``observation.joint_positions`` | float64 (14,) [rad] |
| ``/observations/gripper`` | ``observation.gripper`` | float64 (2,) [m] |
| ``/labels/completion`` | ``labels.completion`` | float64 (1,) (paper eq. 8) |
| ``/labels/centre_weight`` | ``labels.centre_weight`` | float64 (1,) (paper eq. 4) |
| ``/labels/contact_uv`` | ``labels.contact_uv`` | float64 (2,) [px], NaN = no contact |
| ``/labels/contact_world`` | ``labels.contact_world`` | float64 (3,) [m], NaN = no contact |
| ``/observations/qpos``, ``/action`` | ``vitac.state_float64``, ``vitac.action_float64`` | float64 (16,) |
| ``/observations/timestamps`` | ``vitac.timestamp_s`` | float64 (1,) [s] |
| ``/action_raw/cartesian``, ``/action_raw/joint`` | ``vitac.action_raw_cartesian``, ``vitac.action_raw_joint`` | float64 (16,) |

Why the float64 copies: our state and action are float64 and use its precision (quaternion
components near 1e-9), so float32 ``observation.state``/``action`` (LeRobot's convention, what
its policies read) cannot carry them exactly; import reads the ``vitac.*`` copies when present,
so the round trip is exact. Their names start neither with ``observation`` nor ``action``, so
LeRobot's ``dataset_to_policy_features`` does not take them for policy inputs or outputs.
``timestamp`` is ``frame_index / fps`` (LeRobot finds video frames by it); the recorded time
is ``vitac.timestamp_s``. Optional rows appear when every exported episode has them.

Kept outside the frame table (``meta/vitac/``): each episode's :class:`EpisodeMeta`, outcome,
events and label provenance (``episodes.json``) and its tactile reference frame
(``/calibration/tactile_reference``) as a lossless PNG (``tactile_reference/episode-NNNNNN.png``):
one frame per episode, not per step, and exact, since contact extraction subtracts it.
Simulator truth (``/sim``) and recorded predictions (``/predictions``) are not exported.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vitac.runtime.datasets.lerobot_schema import CAMERA_NAMES, DEFAULT_FEATURES
from vitac.runtime.spaces import ARM_JOINT_NAMES, CARTESIAN_NAMES, GRIPPER_NAMES, element_names

__all__ = ["Column", "COLUMNS", "CAMERA_FEATURES", "VITAC_META_DIR", "VITAC_EPISODES_JSON", "VITAC_FORMAT",
           "reference_png", "build_features", "columns_of", "episode_columns", "task_of"]

VITAC_META_DIR = "meta/vitac"
VITAC_EPISODES_JSON = VITAC_META_DIR + "/episodes.json"
VITAC_FORMAT = "vitac-lerobot/1"
#: our camera -> its LeRobot video feature
CAMERA_FEATURES = {"top": "observation.images.top", "tactile": "observation.images.tactile"}


def reference_png(episode_index: int) -> str:
    """Relative path of an episode's tactile reference frame."""
    return f"{VITAC_META_DIR}/tactile_reference/episode-{episode_index:06d}.png"


@dataclass(frozen=True)
class Column:
    """One numeric per-frame feature: its LeRobot name, dtype, length, names and episode-file source.

    Attributes:
        feature: LeRobot feature name. dtype: ``float32``/``float64``. size: elements per frame.
        source: the :class:`~vitac.runtime.episode.reader.Episode` attribute (``labels.x`` for a label).
        names: element names (None for a scalar). optional: only when every episode has the source.
    """

    feature: str
    dtype: str
    size: int
    source: str
    names: tuple[str, ...] | None = None
    optional: bool = False


COLUMNS: tuple[Column, ...] = (
    Column("observation.state", "float32", 16, "qpos"),
    Column("action", "float32", 16, "action"),
    Column("observation.ee_pose", "float64", 14, "ee_pose", CARTESIAN_NAMES[:14]),
    Column("observation.joint_positions", "float64", 14, "joint_positions", ARM_JOINT_NAMES),
    Column("observation.gripper", "float64", 2, "gripper", GRIPPER_NAMES),
    Column("labels.completion", "float64", 1, "labels.completion", optional=True),
    Column("labels.centre_weight", "float64", 1, "labels.centre_weight", optional=True),
    Column("labels.contact_uv", "float64", 2, "labels.contact_uv", ("u_px", "v_px"), optional=True),
    Column("labels.contact_world", "float64", 3, "labels.contact_world", ("x_m", "y_m", "z_m"), optional=True),
    Column("vitac.state_float64", "float64", 16, "qpos"),
    Column("vitac.action_float64", "float64", 16, "action"),
    Column("vitac.timestamp_s", "float64", 1, "timestamps"),
    Column("vitac.action_raw_cartesian", "float64", 16, "action_cartesian", CARTESIAN_NAMES, optional=True),
    Column("vitac.action_raw_joint", "float64", 16, "action_joint", ARM_JOINT_NAMES + GRIPPER_NAMES, optional=True),
)


def _source(episode: Any, source: str) -> np.ndarray | None:
    obj = episode
    for part in source.split("."):
        obj = getattr(obj, part, None) if obj is not None else None
    return None if obj is None else np.asarray(obj, dtype=float)


def columns_of(episodes: list[Any]) -> list[Column]:
    """The columns every one of ``episodes`` can fill (required ones always)."""
    return [c for c in COLUMNS if not c.optional or all(_source(ep, c.source) is not None for ep in episodes)]


def build_features(columns: list[Column], state_space: str, sizes: dict[str, tuple[int, int]],
                   video_info: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The ``info.json`` features: numeric columns and cameras in our order, then LeRobot's defaults.

    Args:
        columns: from :func:`columns_of`. state_space: names ``observation.state``/``action``.
        sizes: camera -> (height, width) [px]. video_info: camera -> ``info`` of its stream.
    """
    names = list(element_names(state_space))
    out: dict[str, dict[str, Any]] = {}
    for c in columns:
        if c.feature == "observation.ee_pose":  # the cameras after state and action, as LeRobot records
            for cam, key in CAMERA_FEATURES.items():
                h, w = sizes[cam]
                out[key] = {"dtype": "video", "shape": [h, w, 3], "names": list(CAMERA_NAMES),
                            "info": video_info[cam]}
        col_names = names if c.source in ("qpos", "action") else (list(c.names) if c.names else None)
        out[c.feature] = {"dtype": c.dtype, "shape": [c.size], "names": col_names}
    out.update({k: dict(v) for k, v in DEFAULT_FEATURES.items()})
    return out


def episode_columns(episode: Any, columns: list[Column]) -> dict[str, np.ndarray]:
    """feature -> ``(T, size)`` array of its dtype, from an open episode."""
    n = len(episode)
    return {c.feature: _source(episode, c.source).reshape(n, c.size).astype(c.dtype) for c in columns}


def task_of(meta: Any) -> str:
    """The LeRobot task string of an episode: ``trace the <object>``."""
    return f"trace the {meta.object}"
