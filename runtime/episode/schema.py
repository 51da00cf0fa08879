"""What an episode file holds: its HDF5 layout, schema version, metadata and labels.

Layout (DESIGN.md "Data: the episode file"; a superset of the original ACT layout, so ACT
tooling reads ``/observations/qpos`` and ``/action`` as ``(T, 16)`` float64 arrays):

- root attrs: ``schema`` (``"vitac-episode/1"``), ``fps`` [Hz], ``sim``, ``object``,
  ``object_kind``, ``robot``, ``state_space``, ``notes``, ``extra`` (JSON), ``n_frames``,
  ``duration_s`` [s], ``created_utc``, ``outcome`` (JSON, when set) and the closing mark
  ``complete = True`` written by :meth:`~vitac.runtime.episode.writer.EpisodeWriter.close`
  (``recovered = True`` as well when :func:`~vitac.runtime.episode.maintenance.recover` closed it).
- ``/observations/images/<camera>`` (``top``, ``tactile``): ``(T,)`` variable-length uint8,
  one compressed image per frame. Dataset attrs: ``codec`` (``png`` | ``jpeg`` | ``raw``),
  ``width``/``height`` [px], ``channels`` (3), ``color_order`` (``RGB``: the file stores RGB
  semantics; OpenCV's BGR is converted at encode/decode), ``jpeg_quality``, ``png_level``.
- ``/observations/ee_pose`` ``(T, 14)`` [m, unit quaternion ``qw qx qy qz`` on ``qw >= 0``],
  ``/observations/joint_positions`` ``(T, 14)`` [rad], ``/observations/gripper`` ``(T, 2)``
  [m], ``/observations/qpos`` ``(T, 16)``, ``/observations/timestamps`` ``(T,)`` [s] from the
  episode start.
- ``/action`` ``(T, 16)`` in ``state_space``; the leader's raw commands in both spaces where
  known at ``/action_raw/cartesian`` and ``/action_raw/joint`` ``(T, 16)`` (HDF5 cannot hold a
  dataset ``/action`` and a group ``/action/...``; docs/contracts.md).
- ``/sim/<key>`` ``(T, ...)`` simulator ground truth, ``/predictions/<key>`` ``(T, ...)``
  policy outputs recorded by the controller: float64, NaN on frames that did not give the key.
- ``/labels/contact_uv`` ``(T, 2)`` [px] (NaN = no contact), ``/labels/completion`` ``(T,)``,
  ``/labels/centre_weight`` ``(T,)``, ``/labels/contact_world`` ``(T, 3)`` [m]; attr ``info``
  (JSON). Written by :func:`~vitac.runtime.episode.maintenance.write_labels`, computed by
  :mod:`vitac.runtime.labeller`.
- ``/events``: ``(E,)`` variable-length strings, one JSON object per event
  (``time_s``, ``kind``, ``message``, plus its data).
- ``/calibration/tactile_reference`` (optional): RGB uint8 ``(H, W, 3)`` frame of the untouched
  gel, the reference for contact extraction
  (:meth:`~vitac.runtime.episode.writer.EpisodeWriter.set_tactile_reference`).
- checksums (:mod:`vitac.runtime.episode.integrity`; absent from files written before them,
  which still read): Fletcher-32 on every numeric dataset; ``/checksums/images/<camera>``
  ``(T,)`` uint32, the CRC32 of each coded image; ``/checksums/events`` ``(E,)`` uint32, of
  each event; root attribute ``checksums_attrs``, the CRC32 of every attribute (JSON
  ``{object path: {attribute: crc}}``).

The outcome a person gives a recorded trial (root attribute ``outcome_label``) is written by
:mod:`vitac.runtime.evaluation.outcome_label`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import EpisodeError, InputError, describe_array

__all__ = ["EpisodeMeta", "Labels", "partial_path", "check_schema", "SCHEMA", "SCHEMA_NAME", "SCHEMA_VERSION",
           "SUPPORTED_VERSIONS", "CAMERAS", "PARTIAL_SUFFIX", "EPISODE_SUFFIXES"]

SCHEMA_NAME = "vitac-episode"
SCHEMA_VERSION = 1
#: The root attribute ``schema`` of every file this version writes.
SCHEMA = f"{SCHEMA_NAME}/{SCHEMA_VERSION}"
SUPPORTED_VERSIONS = (1,)
CAMERAS: tuple[str, ...] = ("top", "tactile")
PARTIAL_SUFFIX = ".partial"
#: File name endings of complete episode files.
EPISODE_SUFFIXES = (".hdf5", ".h5")

#: append() argument -> (dataset path, per-frame shape).
REQUIRED_DATASETS = {
    "ee_pose": ("observations/ee_pose", (14,)),
    "joint_positions": ("observations/joint_positions", (14,)),
    "gripper": ("observations/gripper", (2,)),
    "qpos": ("observations/qpos", (16,)),
    "action": ("action", (16,)),
}
OPTIONAL_DATASETS = {"action_cartesian": ("action_raw/cartesian", (16,)), "action_joint": ("action_raw/joint", (16,))}
TIMESTAMPS_DATASET = "observations/timestamps"
#: Offsets of the two quaternions ``qw qx qy qz`` in the (14,) ``ee_pose`` and (16,) Cartesian vectors.
QUAT_OFFSETS = (3, 10)


class EpisodeMeta(ConfigModel):
    """What an episode is: stored as root attributes of the file.

    Attributes:
        fps: policy/recording rate in [Hz].
        sim: recorded in the simulator.
        object: object name (``shoelace``, ``towel``...).
        object_kind: ``1d`` (cable-like) or ``2d`` (cloth hem).
        robot: robot model name.
        state_space: space of ``/observations/qpos`` and ``/action``.
        notes: free-form text.
        extra: free-form JSON-able data (``tactile_pad``, ``transform_pad_to_tcp``, seeds...).
    """

    fps: float = Field(30.0, gt=0)
    sim: bool
    object: str
    object_kind: Literal["1d", "2d"]
    robot: str = "yumi"
    state_space: Literal["cartesian", "joint"] = "cartesian"
    notes: str = ""
    extra: dict[str, Any] = Field(default_factory=dict)


@dataclass
class Labels:
    """Per-frame labels of one episode, as stored under ``/labels``.

    Attributes:
        contact_uv: ``(T, 2)`` contact pixel ``(u, v)`` [px]; NaN rows = no contact.
        completion: ``(T,)`` completion index ``I_t`` in [0, 1] (paper eq. 8; no-contact rule
            in :mod:`vitac.runtime.labeller`).
        centre_weight: ``(T,)`` centre weight ``w_t`` in (0, 1] (paper eq. 4).
        contact_world: optional ``(T, 3)`` contact point in the robot base frame [m]; NaN
            rows = no contact.
        info: provenance (fixed point, final point, pad, extractor settings...), JSON-able.

    Raises:
        InputError: shapes disagree, or values are out of range / non-finite.
    """

    contact_uv: np.ndarray
    completion: np.ndarray
    centre_weight: np.ndarray
    contact_world: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.contact_uv = np.asarray(self.contact_uv, dtype=float)
        self.completion = np.asarray(self.completion, dtype=float)
        self.centre_weight = np.asarray(self.centre_weight, dtype=float)
        t = self.completion.shape[0] if self.completion.ndim == 1 else -1
        if t < 0:
            raise InputError("labels.completion", "(T,)", describe_array(self.completion))
        if self.contact_uv.shape != (t, 2):
            raise InputError("labels.contact_uv", f"({t}, 2)", describe_array(self.contact_uv))
        if self.centre_weight.shape != (t,):
            raise InputError("labels.centre_weight", f"({t},)", describe_array(self.centre_weight))
        if not np.all(np.isfinite(self.completion)) or np.any((self.completion < 0) | (self.completion > 1)):
            raise InputError("labels.completion", "finite values in [0, 1]",
                             f"range [{np.nanmin(self.completion)}, {np.nanmax(self.completion)}]")
        if not np.all(np.isfinite(self.centre_weight)) or np.any((self.centre_weight <= 0) | (self.centre_weight > 1)):
            raise InputError("labels.centre_weight", "finite values in (0, 1]", "values outside")
        if self.contact_world is not None:
            self.contact_world = np.asarray(self.contact_world, dtype=float)
            if self.contact_world.shape != (t, 3):
                raise InputError("labels.contact_world", f"({t}, 3)", describe_array(self.contact_world))

    def __len__(self) -> int:
        return int(self.completion.shape[0])

    @property
    def has_contact(self) -> np.ndarray:
        """``(T,)`` bool: whether the frame had a contact."""
        return np.all(np.isfinite(self.contact_uv), axis=1)


def partial_path(path: str | Path) -> Path:
    """The temporary name ``<final>.partial`` a writer uses for ``path``."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


def check_schema(f: h5py.File, path: Path) -> None:
    """Raise EpisodeError unless ``f`` is a vitac episode file of a version this code reads."""
    schema = f.attrs.get("schema")
    if schema is None:
        raise EpisodeError(path, "is not a vitac episode file (HDF5 without a 'schema' attribute: a foreign file)")
    schema = schema.decode() if isinstance(schema, bytes) else str(schema)
    name, _, version = schema.partition("/")
    if name != SCHEMA_NAME:
        raise EpisodeError(path, f"is not a vitac episode file (schema {schema!r}, expected {SCHEMA!r})")
    if not version.isdigit() or int(version) not in SUPPORTED_VERSIONS:
        raise EpisodeError(path, f"has episode schema version {version!r}; this vitac reads versions "
                           f"{list(SUPPORTED_VERSIONS)} (upgrade vitac-tracing)")

