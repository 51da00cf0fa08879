"""The HDF5 episode file: one demonstration or deployment run, written crash-safely, read lazily.

Layout (DESIGN.md "Data: the episode file"; a superset of the original ACT layout, so ACT
tooling reads ``/observations/qpos`` and ``/action`` as ``(T, 16)`` float64 arrays):

- root attrs: ``schema`` (``"vitac-episode/1"``), ``fps`` [Hz], ``sim``, ``object``,
  ``object_kind``, ``robot``, ``state_space``, ``notes``, ``extra`` (JSON), ``n_frames``,
  ``duration_s`` [s], ``created_utc``, ``outcome`` (JSON, when set) and the closing mark
  ``complete = True`` written by :meth:`EpisodeWriter.close` (``recovered = True`` as well when
  :func:`recover` closed it).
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
  (JSON). Written by :func:`write_labels` (see :mod:`vitac.runtime.labels`).
- ``/events``: ``(E,)`` variable-length strings, one JSON object per event
  (``time_s``, ``kind``, ``message``, plus its data).
- ``/calibration/tactile_reference`` (optional): RGB uint8 ``(H, W, 3)`` frame of the untouched
  gel, the reference for contact extraction (:meth:`EpisodeWriter.set_tactile_reference`).

Image codecs, chosen by measurement (480x480 RGB, 40 synthetic GelSight-like tactile frames
and 10 top-camera-like frames from :mod:`vitac.runtime.benches.synthetic_tactile`, OpenCV 5,
contended 2-core machine):

=========  ===============  ==============  ===========================================
codec      tactile kB/frame top kB/frame    contact shift vs lossless (median / max)
=========  ===============  ==============  ===========================================
PNG l1     430 (enc 19 ms)  390 (15 ms)     0 / 0 px (labels exactly recomputable)
JPEG q95   69 (enc 1 ms)    48              0.07 / 1.6 px, no detection flips
JPEG q90   40               26              0.07 / 2.3 px, no detection flips
JPEG q75   19               11              0.10 / 2.3 px, no detection flips
=========  ===============  ==============  ===========================================

On the simulator's own 480x480 renders (shoelace, 20 frames) PNG is 409 kB (tactile) and
177 kB (top) per frame, JPEG q95 66/40 kB and JPEG q90 40/29 kB, and JPEG shifts contacts
by a median 0.02 px (max 0.1 px with the stored reference frame, 1.7 px without).

So the top camera defaults to JPEG q90 (15x smaller than PNG; nothing is computed from it
but the policy input), and the tactile image to lossless PNG level 1 (levels 3-9 save < 2 %
on noisy sensor images and cost 1.3-40x the time) because the labels are computed from it and
must be recomputable exactly. Where disk or bandwidth matter more (30 fps of PNG tactile is
~13 MB/s), ``tactile="jpeg"`` with ``jpeg_quality=95`` shifts contacts by < 0.1 px typically
(< 2 px worst case, i.e. < 0.1 mm at the default 20,000 px/m); both are per-camera options.

Crash safety: the writer writes ``<final>.partial`` in the same directory, buffers frames in
memory and writes + ``flush()``-es every ``flush_every`` frames; :meth:`EpisodeWriter.close`
writes the closing mark and ``os.replace``-s to the final name. A crash never leaves a file
under the final name; the ``.partial`` can be opened with ``Episode.open(path,
allow_partial=True)`` or finalised with :func:`recover` (``vitac episode recover``), losing at
most the frames since the last flush (with ``encode_workers``, also those still being encoded,
at most ``4 * flush_every``). HDF5 is not journaled: a kill *during* a flush can in principle
leave the ``.partial`` unreadable; 12 of 12 SIGKILLs at random moments of a recording were
recovered in testing.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import enum
import json
import logging
import os
import shutil
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Literal

import cv2
import h5py
import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel, build_config
from vitac.runtime.errors import ConfigError, EpisodeError, InputError, describe_array
from vitac.runtime.labels import Labels

__all__ = ["EpisodeMeta", "EpisodeWriter", "Episode", "ImageCodec", "write_labels", "update_episode", "list_episodes",
           "recover", "partial_path", "SCHEMA", "SCHEMA_VERSION", "CAMERAS", "PARTIAL_SUFFIX"]

log = logging.getLogger(__name__)

SCHEMA_NAME = "vitac-episode"
SCHEMA_VERSION = 1
SCHEMA = f"{SCHEMA_NAME}/{SCHEMA_VERSION}"
SUPPORTED_VERSIONS = (1,)
CAMERAS: tuple[str, ...] = ("top", "tactile")
PARTIAL_SUFFIX = ".partial"
EPISODE_SUFFIXES = (".hdf5", ".h5")

#: append() argument -> (dataset path, per-frame shape).
_REQUIRED = {
    "ee_pose": ("observations/ee_pose", (14,)),
    "joint_positions": ("observations/joint_positions", (14,)),
    "gripper": ("observations/gripper", (2,)),
    "qpos": ("observations/qpos", (16,)),
    "action": ("action", (16,)),
}
_OPTIONAL = {"action_cartesian": ("action_raw/cartesian", (16,)), "action_joint": ("action_raw/joint", (16,))}
_TIMESTAMPS = "observations/timestamps"
_QUAT_OFFSETS = (3, 10)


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


class ImageCodec(ConfigModel):
    """How one camera's frames are compressed in the file.

    Attributes:
        codec: ``png`` (lossless), ``jpeg`` (lossy) or ``raw`` (uncompressed bytes).
        jpeg_quality: JPEG quality 1-100.
        png_level: PNG zlib level 0-9 (1 = fast, files within a few % of level 9 on noisy images).
    """

    codec: Literal["png", "jpeg", "raw"]
    jpeg_quality: int = Field(90, ge=1, le=100)
    png_level: int = Field(1, ge=0, le=9)

    def encode(self, rgb: np.ndarray) -> np.ndarray:
        """RGB uint8 ``(H, W, 3)`` -> 1-D uint8 bytes of the coded image."""
        if self.codec == "raw":
            return np.ascontiguousarray(rgb).reshape(-1).copy()
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        if self.codec == "jpeg":
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        else:
            ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, self.png_level])
        if not ok:  # pragma: no cover - OpenCV refuses only malformed arrays, checked before
            raise InputError("image", f"an image OpenCV can encode as {self.codec}", describe_array(rgb))
        return buf.reshape(-1)


def _decode(data: np.ndarray, codec: str, height: int, width: int, where: str, path: Path) -> np.ndarray:
    """1-D uint8 coded bytes -> RGB uint8 ``(height, width, 3)``; EpisodeError if corrupt."""
    if codec == "raw":
        if data.size != height * width * 3:
            raise EpisodeError(path, f"{where}: raw image has {data.size} bytes, expected {height * width * 3}")
        return data.reshape(height, width, 3)
    bgr = cv2.imdecode(np.asarray(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.shape != (height, width, 3):
        raise EpisodeError(path, f"{where}: cannot decode the {codec} image to ({height}, {width}, 3)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _codec(value: "ImageCodec | str | dict", camera: str) -> ImageCodec:
    if isinstance(value, ImageCodec):
        return value
    if isinstance(value, str):
        value = {"codec": value}
    try:
        return build_config(ImageCodec, value)
    except ConfigError as exc:
        raise ConfigError(f"{camera}.{exc.field}", exc.value, exc.reason) from None


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, enum.Enum):
        return x.value
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def _dumps(value: Any, name: str) -> str:
    try:
        return json.dumps(value, default=_json_default, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise InputError(name, "JSON-serialisable data", str(exc)) from None


def partial_path(path: str | Path) -> Path:
    """The temporary name ``<final>.partial`` a writer uses for ``path``."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


class EpisodeWriter:
    """Writes one episode file frame by frame; a context manager.

    Frames are validated on :meth:`append`, images encoded there, and everything is written
    in blocks every ``flush_every`` frames to ``<path>.partial``. :meth:`close` marks the file
    complete and renames it to ``path``. Leaving a ``with`` block through an exception
    flushes and keeps the ``.partial`` (for :func:`recover`) instead of finalising; call
    :meth:`close` yourself to finalise a faulted run, or :meth:`discard` to delete it.
    Not thread-safe: one thread appends.

    Args:
        path: final file name (``.hdf5``).
        meta: what the episode is.
        top: codec of the top camera (name, dict or :class:`ImageCodec`); default JPEG q90.
        tactile: codec of the tactile image; default lossless PNG.
        flush_every: frames between writes to disk (the most a crash can lose).
        overwrite: replace an existing file/partial at ``path`` instead of refusing.
        encode_workers: threads that encode images in the background (OpenCV releases the
            GIL); 0 encodes inside :meth:`append`. A 480x480 PNG costs 15-20 ms, so a
            recorder on a 30 Hz control thread should use 1-2.

    Raises:
        EpisodeError: ``path`` (or its ``.partial``) exists and ``overwrite`` is False, or its
            directory does not exist.
        ConfigError: a bad codec option.
    """

    def __init__(self, path: str | Path, meta: EpisodeMeta, *, top: "ImageCodec | str | dict" = "jpeg",
                 tactile: "ImageCodec | str | dict" = "png", flush_every: int = 30, overwrite: bool = False,
                 encode_workers: int = 0):
        self.path = Path(path)
        self.partial = partial_path(self.path)
        if not isinstance(meta, EpisodeMeta):
            raise InputError("meta", "EpisodeMeta", type(meta).__name__)
        if flush_every < 1:
            raise ConfigError("flush_every", flush_every, "must be >= 1")
        if encode_workers < 0:
            raise ConfigError("encode_workers", encode_workers, "must be >= 0")
        self.meta = meta
        self.codecs = {"top": _codec(top, "top"), "tactile": _codec(tactile, "tactile")}
        self.flush_every = int(flush_every)
        if not self.path.parent.is_dir():
            raise EpisodeError(self.path, f"directory {str(self.path.parent)!r} does not exist")
        for p in (self.path, self.partial):
            if p.exists() and not overwrite:
                raise EpisodeError(p, "already exists (pass overwrite=True to replace it"
                                   + (", or `vitac episode recover` it)" if p == self.partial else ")"))
        self._n = 0
        self._n_flushed = 0
        self._last_timestamp = -np.inf
        self._image_shapes: dict[str, tuple[int, int]] = {}
        self._shapes: dict[str, tuple[int, ...]] = {}
        self._rows: dict[str, list[np.ndarray | None]] = {}
        self._images: dict[str, list[np.ndarray | Future]] = {c: [] for c in CAMERAS}
        self._events: list[str] = []
        self._outcome: dict | None = None
        self._closed = False
        self._final: Path | None = None
        self._extra_json = _dumps(meta.extra, "meta.extra")  # refuse non-JSON extras before creating a file
        try:
            self._file = h5py.File(self.partial, "w")
        except OSError as exc:
            raise EpisodeError(self.partial, f"cannot be created: {exc}") from None
        self._init_file()
        self._pool = ThreadPoolExecutor(encode_workers, thread_name_prefix="episode-encode") if encode_workers else None

    # -- construction -------------------------------------------------------------------
    def _init_file(self) -> None:
        f, m = self._file, self.meta
        f.attrs.update({"schema": SCHEMA, "fps": float(m.fps), "sim": bool(m.sim), "object": m.object,
                        "object_kind": m.object_kind, "robot": m.robot, "state_space": m.state_space,
                        "notes": m.notes, "extra": self._extra_json, "n_frames": 0,
                        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")})
        images = f.create_group("observations/images")
        for cam, codec in self.codecs.items():
            ds = images.create_dataset(cam, shape=(0,), maxshape=(None,), chunks=(64,),
                                       dtype=h5py.vlen_dtype(np.uint8))
            ds.attrs.update({"codec": codec.codec, "jpeg_quality": codec.jpeg_quality, "png_level": codec.png_level,
                             "channels": 3, "color_order": "RGB", "width": 0, "height": 0})
        f.create_dataset("events", shape=(0,), maxshape=(None,), chunks=(64,), dtype=h5py.string_dtype())
        for ds_path, shape in [*_REQUIRED.values(), (_TIMESTAMPS, ())]:
            f.create_dataset(ds_path, shape=(0,) + shape, maxshape=(None,) + shape, dtype="f8",
                             chunks=(128,) + shape, fillvalue=np.nan)
            self._register(ds_path, shape)

    def _register(self, ds_path: str, shape: tuple[int, ...]) -> None:
        """Start buffering a per-frame dataset (NaN rows for frames before it appeared)."""
        self._shapes[ds_path] = shape
        self._rows[ds_path] = [None] * (self._n - self._n_flushed)

    # -- appending ----------------------------------------------------------------------
    def _image(self, camera: str, image: Any) -> np.ndarray:
        a = np.asarray(image)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            raise InputError(camera, "RGB uint8 (H, W, 3)", describe_array(a))
        hw = a.shape[:2]
        expected = self._image_shapes.get(camera)
        if expected is not None and expected != hw:
            raise InputError(camera, f"uint8 {expected + (3,)} (constant size per camera)", describe_array(a))
        return a

    def _vector(self, name: str, value: Any, shape: tuple[int, ...], quaternions: bool) -> np.ndarray:
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise InputError(name, f"float array {shape}", type(value).__name__) from None
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise InputError(name, f"finite float {shape}", describe_array(a)
                             + ("" if a.shape != shape else " with non-finite values"))
        if quaternions:
            for off in _QUAT_OFFSETS:
                q = a[off:off + 4]
                norm = float(np.linalg.norm(q))
                if abs(norm - 1.0) > 1e-3:
                    raise InputError(f"{name}[{off}:{off + 4}]", "a unit quaternion (qw, qx, qy, qz)",
                                     f"norm {norm:.6f}")
                if q[0] < 0:
                    a[off:off + 4] = -q
        return a

    def _free(self, group: str, data: dict | None) -> dict[str, np.ndarray]:
        """Validate a ``sim``/``predictions`` dict into dataset path -> float array."""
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
            shape = self._shapes.get(ds_path)
            if shape is not None and a.shape != shape:
                raise InputError(f"{group}.{key}", f"float {shape} (as on the first frame that gave it)",
                                 describe_array(a))
            out[ds_path] = a
        return out

    def append(self, *, top: np.ndarray, tactile: np.ndarray, ee_pose: np.ndarray, joint_positions: np.ndarray,
               gripper: np.ndarray, qpos: np.ndarray, action: np.ndarray, action_cartesian: np.ndarray | None = None,
               action_joint: np.ndarray | None = None, timestamp: float | None = None,
               sim: dict[str, float | np.ndarray] | None = None,
               predictions: dict[str, np.ndarray] | None = None) -> int:
        """Append one frame; returns its index.

        Args:
            top: top camera RGB uint8 ``(H, W, 3)``, same size every frame.
            tactile: tactile RGB uint8 ``(H, W, 3)``, same size every frame.
            ee_pose: ``(14,)`` both TCP poses [m, unit quaternions; flipped onto ``qw >= 0``].
            joint_positions: ``(14,)`` [rad]. gripper: ``(2,)`` openings [m].
            qpos: ``(16,)`` policy state in ``meta.state_space``. action: ``(16,)`` likewise.
            action_cartesian, action_joint: ``(16,)`` the leader's raw command, when known.
            timestamp: time since the episode start in [s], strictly increasing; default
                ``index / fps``.
            sim: simulator truth, key -> number or array (same shape on every frame).
            predictions: policy outputs, key -> number or array (same shape on every frame).

        Raises:
            InputError: a field has the wrong dtype/shape/values (the message names it).
            EpisodeError: the writer is closed.
        """
        if self._closed:
            raise EpisodeError(self.partial, "append() after close()")
        images = {"top": self._image("top", top), "tactile": self._image("tactile", tactile)}
        cart = self.meta.state_space == "cartesian"
        rows: dict[str, np.ndarray] = {}
        values = {"ee_pose": ee_pose, "joint_positions": joint_positions, "gripper": gripper, "qpos": qpos,
                  "action": action}
        for name, (ds_path, shape) in _REQUIRED.items():
            quats = name == "ee_pose" or (cart and name in ("qpos", "action"))
            rows[ds_path] = self._vector(name, values[name], shape, quats)
        for name, value in (("action_cartesian", action_cartesian), ("action_joint", action_joint)):
            if value is not None:
                ds_path, shape = _OPTIONAL[name]
                rows[ds_path] = self._vector(name, value, shape, name == "action_cartesian")
        if timestamp is None:
            t = self._n / self.meta.fps
        else:
            try:
                t = float(timestamp)
            except (TypeError, ValueError):
                raise InputError("timestamp", "a number [s]", type(timestamp).__name__) from None
            if not np.isfinite(t) or t <= self._last_timestamp:
                raise InputError("timestamp", f"finite and > the previous {self._last_timestamp:.6f} s", repr(t))
        rows[_TIMESTAMPS] = np.array(t)
        rows.update(self._free("sim", sim))
        rows.update(self._free("predictions", predictions))

        # Everything validated: commit the frame.
        for cam, img in images.items():
            self._image_shapes.setdefault(cam, img.shape[:2])
            if self._pool is not None:  # the caller may reuse its buffer: encode a copy
                self._images[cam].append(self._pool.submit(self.codecs[cam].encode, img.copy()))
            else:
                self._images[cam].append(self.codecs[cam].encode(img))
        for ds_path, a in rows.items():
            if ds_path not in self._shapes:
                self._register(ds_path, a.shape)
        for ds_path, buf in self._rows.items():
            buf.append(rows.get(ds_path))
        self._last_timestamp = t
        index = self._n
        self._n += 1
        pending = self._n - self._n_flushed
        if pending >= self.flush_every:
            if self._pool is not None and pending >= 4 * self.flush_every:
                # back-pressure: the encoders fall behind; wait for the oldest frame only, which
                # paces the caller at the encoders' rate instead of stalling it for a whole backlog
                for bufs in self._images.values():
                    if isinstance(bufs[0], Future):
                        bufs[0].result()
            self.flush(wait=False)
        return index

    def add_event(self, time_s: float, kind: str, message: str, **data: Any) -> None:
        """Record an event (fault, stop reason, operator note) at ``time_s`` [s] from the start."""
        if self._closed:
            raise EpisodeError(self.partial, "add_event() after close()")
        self._events.append(_dumps({"time_s": float(time_s), "kind": str(kind), "message": str(message), **data},
                                   "event data"))

    def set_tactile_reference(self, image: np.ndarray) -> None:
        """Store a frame of the untouched gel (RGB uint8, the tactile size) for contact extraction.

        Written at once to ``/calibration/tactile_reference`` (replacing an earlier one); the
        labeller hands it to the contact extractor (``ContactExtractor.set_reference``).
        """
        if self._closed:
            raise EpisodeError(self.partial, "set_tactile_reference() after close()")
        a = self._image("tactile_reference", image)
        size = self._image_shapes.get("tactile")
        if size is not None and a.shape[:2] != size:
            raise InputError("tactile_reference", f"uint8 {size + (3,)} (the tactile image size)", describe_array(a))
        self._image_shapes.setdefault("tactile", a.shape[:2])
        g = self._file.require_group("calibration")
        if "tactile_reference" in g:
            del g["tactile_reference"]
        g.create_dataset("tactile_reference", data=a, compression="gzip", compression_opts=1)
        g["tactile_reference"].attrs["color_order"] = "RGB"

    def set_outcome(self, outcome: dict) -> None:
        """Set the run's outcome (a JSON-able dict: ``outcome``, ``completion_ratio``...)."""
        if not isinstance(outcome, dict):
            raise InputError("outcome", "a dict", type(outcome).__name__)
        _dumps(outcome, "outcome")
        self._outcome = dict(outcome)

    def __len__(self) -> int:
        return self._n

    # -- writing ------------------------------------------------------------------------
    def flush(self, wait: bool = True) -> None:
        """Write the buffered frames and events to the ``.partial`` file and flush it to disk.

        Args:
            wait: wait for background image encodes. With ``wait=False`` (what :meth:`append`
                uses) only the leading frames whose images are encoded are written, so the
                caller's thread never waits for an encoder.
        """
        if self._closed:
            return
        f, n0 = self._file, self._n_flushed
        k = self._n - n0
        if not wait and self._pool is not None:
            k = 0
            while k < self._n - n0 and all(not isinstance(b[k], Future) or b[k].done() for b in self._images.values()):
                k += 1
            if k == 0 and not self._events:
                return
        n1 = n0 + k
        if k:
            for cam, bufs in self._images.items():
                ds = self._file["observations/images"][cam]
                if ds.attrs["width"] == 0 and cam in self._image_shapes:
                    h, w = self._image_shapes[cam]
                    ds.attrs["height"], ds.attrs["width"] = h, w
                ds.resize((n1,))
                for i, buf in enumerate(bufs[:k]):
                    ds[n0 + i] = buf.result() if isinstance(buf, Future) else buf
                del bufs[:k]
            for ds_path, buf in self._rows.items():
                shape = self._shapes[ds_path]
                if ds_path not in f:
                    f.create_dataset(ds_path, shape=(n0,) + shape, maxshape=(None,) + shape, dtype="f8",
                                     chunks=(128,) + shape, fillvalue=np.nan)
                block = np.full((k,) + shape, np.nan)
                for i, row in enumerate(buf[:k]):
                    if row is not None:
                        block[i] = row
                ds = f[ds_path]
                ds.resize((n1,) + shape)
                ds[n0:n1] = block
                del buf[:k]
                if ds_path == _TIMESTAMPS:
                    f.attrs["duration_s"] = float(block[-1] + 1.0 / self.meta.fps)
            self._n_flushed = n1
        if self._events:
            ds = f["events"]
            e0 = ds.shape[0]
            ds.resize((e0 + len(self._events),))
            ds[e0:] = self._events
            self._events.clear()
        f.attrs["n_frames"] = n1
        if self._outcome is not None:
            f.attrs["outcome"] = _dumps(self._outcome, "outcome")
        f.flush()

    def close(self) -> Path:
        """Flush, write the closing mark, and rename to the final name; returns it. Idempotent."""
        if self._final is not None:
            return self._final
        if self._closed:
            raise EpisodeError(self.partial, "writer was discarded or abandoned; it cannot be finalised")
        self.flush()
        self._file.attrs["complete"] = True
        self._file.flush()
        self._file.close()
        self._closed = True
        self._stop_pool()
        _fsync_file(self.partial)
        os.replace(self.partial, self.path)
        _fsync_dir(self.path.parent)
        self._final = self.path
        return self.path

    def abandon(self) -> Path:
        """Flush and close without the closing mark, keeping ``<path>.partial``; returns it."""
        if not self._closed:
            self.flush()
            self._file.close()
            self._closed = True
        self._stop_pool()
        return self.partial

    def discard(self) -> None:
        """Close and delete the ``.partial`` file (an aborted recording)."""
        if not self._closed:
            self._file.close()
            self._closed = True
        self._stop_pool()
        if self._final is None:
            self.partial.unlink(missing_ok=True)

    def _stop_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif not self._closed:
            kept = self.abandon()
            log.warning("episode writer left %s unfinished after %s; `vitac episode recover` finalises it",
                        kept, exc_type.__name__)


# ---------------------------------------------------------------------------------------
def _frame_datasets(f: h5py.File) -> dict[str, h5py.Dataset]:
    """Every per-frame dataset (first axis = frame) by path; ``/events`` is not one."""
    out: dict[str, h5py.Dataset] = {}

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset) and name != "events" and not name.startswith("calibration/"):
            out[name] = obj

    f.visititems(visit)
    return out


def _open_h5(path: Path, mode: str, locking: bool | None = None) -> h5py.File:
    if not path.exists():
        raise EpisodeError(path, "does not exist")
    if not path.is_file():
        raise EpisodeError(path, "is not a file")
    if not h5py.is_hdf5(path):
        raise EpisodeError(path, "is not an HDF5 file")
    try:
        try:
            return h5py.File(path, mode, locking=locking)  # None = HDF5's default locking
        except OSError as exc:
            if locking is not False or "flag values don't match" not in str(exc):
                raise
            return h5py.File(path, mode)  # this process holds it open with locking (its own writer)
    except OSError as exc:
        if "unable to lock file" in str(exc):
            raise EpisodeError(path, "is open for writing by another process (a recording in progress?)") from None
        raise EpisodeError(path, f"cannot be opened as HDF5 (truncated or corrupt?): {exc}") from None


def _check_schema(f: h5py.File, path: Path) -> None:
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


def _attr_str(f: h5py.File, key: str, default: str = "") -> str:
    v = f.attrs.get(key, default)
    return v.decode() if isinstance(v, bytes) else str(v)


class Episode:
    """Reader of one episode file: arrays loaded on open, images decoded on demand.

    Open with :meth:`open`; close with :meth:`close` or use as a context manager (the HDF5
    file stays open for image reads). h5py handles do not survive ``fork``: open one
    Episode per process (e.g. lazily inside each DataLoader worker). Reads are not
    thread-safe beyond h5py's global lock (they serialise).

    Attributes:
        path: the file. meta: its :class:`EpisodeMeta`. complete: whether it has the closing mark.
        ee_pose, joint_positions: ``(T, 14)``. gripper: ``(T, 2)``. qpos, action: ``(T, 16)``.
        action_cartesian, action_joint: ``(T, 16)`` or None. timestamps: ``(T,)`` [s].
        labels: :class:`~vitac.runtime.labels.Labels` or None. sim, predictions: key -> ``(T, ...)``.
        outcome: dict or None. events: list of dicts.
        tactile_reference: RGB uint8 ``(H, W, 3)`` untouched-gel frame, or None.
    """

    def __init__(self, path: Path, file: h5py.File, n_frames: int, complete: bool):
        self.path, self._file, self._n, self.complete = path, file, n_frames, complete
        f = file
        try:
            self.meta = EpisodeMeta(
                fps=float(f.attrs["fps"]), sim=bool(f.attrs["sim"]), object=_attr_str(f, "object"),
                object_kind=_attr_str(f, "object_kind"), robot=_attr_str(f, "robot", "yumi"),
                state_space=_attr_str(f, "state_space", "cartesian"), notes=_attr_str(f, "notes"),
                extra=json.loads(_attr_str(f, "extra", "{}")))
        except KeyError as exc:
            raise EpisodeError(path, f"root attribute {exc.args[0]!r} is missing") from None
        except (ValueError, TypeError) as exc:
            raise EpisodeError(path, f"root attributes do not form a valid EpisodeMeta: {exc}") from None
        n = n_frames

        def arr(ds_path: str) -> np.ndarray:
            return np.asarray(f[ds_path][:n], dtype=float)

        self.ee_pose = arr("observations/ee_pose")
        self.joint_positions = arr("observations/joint_positions")
        self.gripper = arr("observations/gripper")
        self.qpos = arr("observations/qpos")
        self.action = arr("action")
        self.timestamps = arr(_TIMESTAMPS)
        self.action_cartesian = arr("action_raw/cartesian") if "action_raw/cartesian" in f else None
        self.action_joint = arr("action_raw/joint") if "action_raw/joint" in f else None
        self.sim = {k: arr(f"sim/{k}") for k in f["sim"]} if "sim" in f else {}
        self.predictions = {k: arr(f"predictions/{k}") for k in f["predictions"]} if "predictions" in f else {}
        self.outcome = json.loads(_attr_str(f, "outcome")) if "outcome" in f.attrs else None
        try:
            self.events = [json.loads(e.decode() if isinstance(e, bytes) else e) for e in f["events"][:]]
        except (ValueError, KeyError) as exc:
            raise EpisodeError(path, f"/events is malformed: {exc}") from None
        self.labels = self._read_labels()
        ref = f.get("calibration/tactile_reference")
        self.tactile_reference: np.ndarray | None = np.asarray(ref[()], dtype=np.uint8) if ref is not None else None
        self._image_datasets = {cam: f["observations/images"][cam] for cam in f["observations/images"]}
        self._cameras = {cam: dict(ds.attrs) for cam, ds in self._image_datasets.items()}

    def _read_labels(self) -> Labels | None:
        f = self._file
        if "labels" not in f:
            return None
        g = f["labels"]
        try:
            return Labels(contact_uv=g["contact_uv"][:], completion=g["completion"][:],
                          centre_weight=g["centre_weight"][:],
                          contact_world=g["contact_world"][:] if "contact_world" in g else None,
                          info=json.loads(g.attrs.get("info", "{}")))
        except (KeyError, InputError, ValueError) as exc:
            raise EpisodeError(self.path, f"/labels is malformed: {exc}") from None

    @classmethod
    def open(cls, path: str | Path, *, allow_partial: bool = False) -> "Episode":
        """Open an episode file.

        Args:
            path: the file.
            allow_partial: accept a file without the closing mark (a ``.partial`` left by a
                crash, or one still being recorded, read without HDF5's file lock: best
                effort); frames are cut to the shortest per-frame dataset.

        Raises:
            EpisodeError: missing, not HDF5, foreign (no vitac ``schema``), unknown schema
                version, no closing mark (unless ``allow_partial``), missing datasets, or
                datasets of inconsistent length.
        """
        path = Path(path)
        # a partial may be a live recording: read it without HDF5's file lock (best effort)
        f = _open_h5(path, "r", locking=False if allow_partial else None)
        try:
            _check_schema(f, path)
            complete = bool(f.attrs.get("complete", False))
            if not complete and not allow_partial:
                raise EpisodeError(path, "has no closing mark: its writer never closed it (a crash or a recording "
                                   "in progress); open it with allow_partial=True or finalise it with "
                                   "`vitac episode recover`")
            datasets = _frame_datasets(f)
            required = [p for p, _ in _REQUIRED.values()] + [_TIMESTAMPS] + [f"observations/images/{c}"
                                                                               for c in CAMERAS]
            missing = [p for p in required if p not in datasets]
            if missing:
                raise EpisodeError(path, f"dataset(s) missing: {', '.join('/' + p for p in missing)}")
            lengths = {p: ds.shape[0] for p, ds in datasets.items()}
            if complete:
                n = int(f.attrs.get("n_frames", lengths[_TIMESTAMPS]))
                bad = {p: k for p, k in lengths.items() if k != n}
                if bad:
                    raise EpisodeError(path, f"datasets disagree with n_frames={n}: "
                                       + ", ".join(f"/{p} has {k}" for p, k in bad.items()))
            else:
                n = min(lengths.values())
            return cls(path, f, n, complete)
        except BaseException:
            f.close()
            raise

    # -- basics -------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._n

    def __enter__(self) -> "Episode":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Close the HDF5 file (images can no longer be read)."""
        if self._file.id.valid:
            self._file.close()

    def __repr__(self) -> str:
        return f"Episode({str(self.path)!r}, {self._n} frames, object={self.meta.object!r})"

    @property
    def schema(self) -> str:
        """The file's schema string (``vitac-episode/1``)."""
        return _attr_str(self._file, "schema")

    @property
    def duration_s(self) -> float:
        """Duration in [s]: last timestamp plus one frame period (0 when empty)."""
        return float(self.timestamps[-1] + 1.0 / self.meta.fps) if self._n else 0.0

    @property
    def cameras(self) -> tuple[str, ...]:
        """Camera names stored in the file."""
        return tuple(self._cameras)

    @property
    def root_attrs(self) -> dict[str, Any]:
        """All root attributes (``created_utc``, ``recovered``...) as Python values."""
        return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in self._file.attrs.items()}

    # -- images -------------------------------------------------------------------------
    def _camera(self, camera: str) -> dict[str, Any]:
        if camera not in self._cameras:
            raise InputError("camera", f"one of {self.cameras}", repr(camera))
        return self._cameras[camera]

    def image_size(self, camera: str) -> tuple[int, int]:
        """``(height, width)`` [px] of ``camera``'s frames."""
        a = self._camera(camera)
        return int(a["height"]), int(a["width"])

    def image_codec(self, camera: str) -> str:
        """Codec name of ``camera``'s frames (``png``, ``jpeg``, ``raw``)."""
        return str(self._camera(camera)["codec"])

    def image_bytes(self, camera: str) -> np.ndarray:
        """``(T,)`` int: stored (compressed) bytes of each frame of ``camera``."""
        self._camera(camera)
        ds = self._image_datasets[camera]
        out = np.zeros(self._n, dtype=np.int64)
        for a in range(0, self._n, 256):
            block = ds[a:min(a + 256, self._n)]
            out[a:a + len(block)] = [x.size for x in block]
        return out

    def image(self, camera: str, index: int) -> np.ndarray:
        """Frame ``index`` of ``camera`` as RGB uint8 ``(H, W, 3)``.

        Raises:
            InputError: unknown camera or index out of range.
            EpisodeError: the stored image cannot be decoded.
        """
        a = self._camera(camera)
        i = int(index)
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise InputError("index", f"a frame index in [0, {self._n})", repr(index))
        if not self._file.id.valid:
            raise EpisodeError(self.path, "is closed")
        data = self._image_datasets[camera][i]
        return _decode(data, str(a["codec"]), int(a["height"]), int(a["width"]),
                       f"/observations/images/{camera}[{i}]", self.path)

    def images(self, camera: str) -> np.ndarray:
        """All frames of ``camera``: RGB uint8 ``(T, H, W, 3)``."""
        h, w = self.image_size(camera)
        out = np.empty((self._n, h, w, 3), dtype=np.uint8)
        for i in range(self._n):
            out[i] = self.image(camera, i)
        return out


@contextlib.contextmanager
def _directory_lock(directory: Path) -> Iterator[None]:
    """Exclusive advisory lock (POSIX ``flock``) on a directory: serialises in-place updates."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - non-POSIX: no cross-process lock
        yield
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def update_episode(path: str | Path) -> Iterator[h5py.File]:
    """Modify a complete episode file atomically; yields the writable ``h5py.File`` of a copy.

    The file is copied to a temporary name in the same directory, the block modifies the
    copy, and the copy is renamed over the original only when the block exits without an
    exception: a crash or an error leaves the original intact. Updates of files in the same
    directory are serialised across processes (``flock`` on the directory), so two writers
    (``vitac label`` and an outcome label from the server) never lose each other's change.

    Raises:
        EpisodeError: the file is not a complete vitac episode file.
    """
    path = Path(path)
    with _directory_lock(path.parent):
        Episode.open(path).close()  # refuse partial / foreign files before touching anything
        tmp = path.with_name(f".{path.name}.update-{os.getpid()}.tmp")
        try:
            shutil.copyfile(path, tmp)
            with h5py.File(tmp, "r+") as f:
                yield f
            _fsync_file(tmp)
            os.replace(tmp, path)
            _fsync_dir(path.parent)
        finally:
            tmp.unlink(missing_ok=True)


def write_labels(path: str | Path, labels: Labels) -> None:
    """Write (or replace) ``/labels`` of a complete episode file, atomically (:func:`update_episode`).

    Raises:
        EpisodeError: the file is not a complete episode file.
        InputError: the label arrays do not have the episode's length.
    """
    path = Path(path)
    if not isinstance(labels, Labels):
        raise InputError("labels", "Labels", type(labels).__name__)
    info = _dumps(labels.info, "labels.info")
    with update_episode(path) as f:
        n = int(f.attrs["n_frames"])
        if len(labels) != n:
            raise InputError("labels", f"arrays of the episode's length {n}", f"length {len(labels)}")
        if "labels" in f:
            del f["labels"]
        g = f.create_group("labels")
        g.create_dataset("contact_uv", data=labels.contact_uv.astype(float))
        g.create_dataset("completion", data=labels.completion.astype(float))
        g.create_dataset("centre_weight", data=labels.centre_weight.astype(float))
        if labels.contact_world is not None:
            g.create_dataset("contact_world", data=labels.contact_world.astype(float))
        g.attrs["info"] = info
        g.attrs["labelled_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def list_episodes(directory: str | Path) -> list[Path]:
    """Complete-named episode files (``*.hdf5``, ``*.h5``; no ``.partial``) in ``directory``, sorted.

    Raises:
        EpisodeError: ``directory`` is not a directory.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise EpisodeError(directory, "is not a directory")
    return sorted(p for p in directory.iterdir()
                  if p.is_file() and p.suffix in EPISODE_SUFFIXES and not p.name.startswith("."))


def recover(path: str | Path, out: str | Path | None = None, *, overwrite: bool = False) -> Path:
    """Finalise a ``.partial`` episode left by a crash; returns the final file.

    Per-frame datasets are cut to their shortest common length, the closing mark is written
    with ``recovered = True`` and an event of kind ``recovered``, and the file is renamed to
    ``out`` (default: ``path`` without ``.partial``). Frames after the last flush are lost.

    Raises:
        EpisodeError: not a vitac episode, already complete, unreadable, or ``out`` exists.
    """
    path = Path(path)
    if out is None:
        if not path.name.endswith(PARTIAL_SUFFIX):
            raise EpisodeError(path, f"recover() expects a '{PARTIAL_SUFFIX}' file or an explicit output name")
        out = path.with_name(path.name[: -len(PARTIAL_SUFFIX)])
    out = Path(out)
    if out.exists() and not overwrite:
        raise EpisodeError(out, "already exists (pass overwrite to replace it)")
    f = _open_h5(path, "r+")
    try:
        _check_schema(f, path)
        if bool(f.attrs.get("complete", False)):
            raise EpisodeError(path, "is already complete; nothing to recover")
        datasets = _frame_datasets(f)
        n = min((ds.shape[0] for ds in datasets.values()), default=0)
        for ds in datasets.values():
            if ds.shape[0] != n:
                ds.resize((n,) + ds.shape[1:])
        fps = float(f.attrs.get("fps", 30.0))
        ts = f[_TIMESTAMPS][:n] if _TIMESTAMPS in f else np.zeros(0)
        f.attrs["n_frames"] = n
        f.attrs["duration_s"] = float(ts[-1] + 1.0 / fps) if n else 0.0
        ev = f["events"]
        ev.resize((ev.shape[0] + 1,))
        ev[-1] = _dumps({"time_s": f.attrs["duration_s"], "kind": "recovered",
                         "message": f"recovered from {path.name}: {n} frames kept"}, "event")
        f.attrs["recovered"] = True
        f.attrs["complete"] = True
    finally:
        f.close()
    _fsync_file(path)
    os.replace(path, out)
    _fsync_dir(out.parent)
    return out
