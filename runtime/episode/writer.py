"""EpisodeWriter: records one episode file frame by frame, crash-safely.

The layout it writes is :mod:`vitac.runtime.episode.schema`; the image codecs and their
measured costs are :mod:`vitac.runtime.episode.codec`.

Crash safety: the writer writes ``<final>.partial`` in the same directory (its header is
flushed at once, so a read-only or full disk is refused by the constructor and no empty
``.partial`` is left), buffers frames in memory and writes + ``flush()``-es them on the first
frame, every ``flush_every`` frames and whenever the oldest buffered frame is
``flush_interval_s`` old (so a kill in the first second keeps the frames recorded before the
last half second); :meth:`EpisodeWriter.close` writes the closing mark and ``os.replace``-s
to the final name. A crash never leaves a file under the final name; the ``.partial`` can be
opened with ``Episode.open(path, allow_partial=True)`` or finalised with
:func:`~vitac.runtime.episode.maintenance.recover` (``vitac episode recover``), losing at most
the frames since the last flush (with ``encode_workers``, also those still being encoded, at
most ``4 * flush_every``). HDF5 is not journaled: a kill *during* a flush can in principle
leave the ``.partial`` unreadable (recover then quarantines it); 12 of 12 SIGKILLs at random
moments of a recording were recovered in testing.

Every dataset and attribute is written with its checksum (:mod:`vitac.runtime.episode.integrity`).
A write that fails (disk full, directory gone read-only) raises
:class:`~vitac.runtime.errors.EpisodeStorageError`; the frames flushed before stay in the
``.partial`` (a ``.partial`` that holds no frame is removed).

Why one module of ~480 lines: the buffer, the flush policy, the checksums of what each flush
wrote and the close/abandon/discard paths share the writer's state (the open file, the
buffered rows, the counts flushed, the failure latch); the row checks, the codecs, the
checksum maths and the index are their own modules (:mod:`~vitac.runtime.episode.row_checks`,
``codec``, ``integrity``, ``index``).
"""
from __future__ import annotations

import datetime as _dt
import logging
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from collections.abc import Callable
from typing import Any

import h5py
import numpy as np

from vitac.runtime.episode.codec import ImageCodec, as_codec, dumps_json
from vitac.runtime.episode.files import fsync_dir, fsync_file, storage_hint
from vitac.runtime.episode.index import refresh_entry
from vitac.runtime.episode.row_checks import check_free_group, check_frame_image, check_frame_vector
from vitac.runtime.episode.integrity import (CHECKED, EVENTS_CRC, IMAGE_CRC_GROUP, crc32, h5_reason, reseal_attrs,
                                             seal_attrs)
from vitac.runtime.episode.schema import (CAMERAS, OPTIONAL_DATASETS, REQUIRED_DATASETS, SCHEMA,
                                          TIMESTAMPS_DATASET, EpisodeMeta, partial_path)
from vitac.runtime.errors import ConfigError, EpisodeError, EpisodeStorageError, InputError, describe_array

__all__ = ["EpisodeWriter"]

log = logging.getLogger(__name__)


class EpisodeWriter:
    """Writes one episode file frame by frame; a context manager.

    Frames are validated on :meth:`append`, images encoded there, and everything is written
    in blocks every ``flush_every`` frames to ``<path>.partial``. :meth:`close` marks the file
    complete and renames it to ``path``. Leaving a ``with`` block through an exception
    flushes and keeps the ``.partial`` (for :func:`~vitac.runtime.episode.maintenance.recover`)
    instead of finalising; call :meth:`close` yourself to finalise a faulted run, or :meth:`discard` to delete it.
    Not thread-safe: one thread appends.

    Args:
        path: final file name (``.hdf5``).
        meta: what the episode is.
        top: codec of the top camera (name, dict or :class:`ImageCodec`); default JPEG q90.
        tactile: codec of the tactile image; default lossless PNG.
        flush_every: frames between writes to disk (the most a crash can lose).
        flush_interval_s: the oldest buffered frame is written once it is this old [s]
            (checked on each append; the first frame is written at once).
        overwrite: replace an existing file/partial at ``path`` instead of refusing.
        encode_workers: threads that encode images in the background (OpenCV releases the
            GIL); 0 encodes inside :meth:`append`. A 480x480 PNG costs 15-20 ms, so a
            recorder on a 30 Hz control thread should use 1-2.

    Raises:
        EpisodeError: ``path`` (or its ``.partial``) exists and ``overwrite`` is False.
        EpisodeStorageError: the directory does not exist, is read-only or the disk is full
            (no ``.partial`` is left behind).
        ConfigError: a bad codec option.
    """

    def __init__(self, path: str | Path, meta: EpisodeMeta, *, top: "ImageCodec | str | dict" = "jpeg",
                 tactile: "ImageCodec | str | dict" = "png", flush_every: int = 30, overwrite: bool = False,
                 encode_workers: int = 0, flush_interval_s: float = 0.5):
        self.path = Path(path)
        self.partial = partial_path(self.path)
        if not isinstance(meta, EpisodeMeta):
            raise InputError("meta", "EpisodeMeta", type(meta).__name__)
        if flush_every < 1:
            raise ConfigError("flush_every", flush_every, "must be >= 1")
        if encode_workers < 0:
            raise ConfigError("encode_workers", encode_workers, "must be >= 0")
        if not (np.isfinite(flush_interval_s) and flush_interval_s > 0):
            raise ConfigError("flush_interval_s", flush_interval_s, "must be a finite number > 0 [s]")
        self.flush_interval_s = float(flush_interval_s)
        self.meta = meta
        self.codecs = {"top": as_codec(top, "top"), "tactile": as_codec(tactile, "tactile")}
        self.flush_every = int(flush_every)
        if not self.path.parent.is_dir():
            raise EpisodeStorageError(self.path, f"directory {str(self.path.parent)!r} does not exist"
                                      + (" (it is a file)" if self.path.parent.exists() else ""))
        for p in (self.path, self.partial):
            if p.exists() and not overwrite:
                raise EpisodeError(p, "already exists (pass overwrite=True to replace it"
                                   + (", or `vitac episode recover` it)" if p == self.partial else ")"))
        self._n = 0
        self._n_flushed = 0
        self._last_timestamp = -np.inf
        self._pending_since: float | None = None  # monotonic time of the oldest unflushed frame
        self._image_shapes: dict[str, tuple[int, int]] = {}
        self._shapes: dict[str, tuple[int, ...]] = {}
        self._rows: dict[str, list[np.ndarray | None]] = {}
        self._images: dict[str, list[np.ndarray | Future]] = {c: [] for c in CAMERAS}
        self._events: list[str] = []
        self._outcome: dict | None = None
        self._closed = False
        self._failure: str | None = None  # why a write failed (the writer is closed then)
        self._final: Path | None = None
        self._extra_json = dumps_json(meta.extra, "meta.extra")  # refuse non-JSON extras before creating a file
        try:
            self._file = h5py.File(self.partial, "w")
        except (OSError, RuntimeError) as exc:  # h5py raises either for a failed write
            if self.partial.is_file() and self.partial.stat().st_size == 0:
                self.partial.unlink()  # an empty file HDF5 created before the write failed
            raise EpisodeStorageError(self.partial, f"cannot be created: {storage_hint(exc)} ({h5_reason(exc)}); "
                                      f"nothing was recorded and no file is left") from None
        try:
            self._init_file()
            self._seal = seal_attrs(self._file)  # then resealed per flush for the attributes it sets
            self._file.flush()  # the header on disk now: a full disk refuses the recording here
        except (OSError, RuntimeError) as exc:
            self._fail_creation(exc)
        self._pool = ThreadPoolExecutor(encode_workers, thread_name_prefix="episode-encode") if encode_workers else None

    # -- construction -------------------------------------------------------------------
    def _fail_creation(self, exc: Exception) -> None:
        """The new ``.partial`` cannot be written: close and remove it, raise EpisodeStorageError."""
        try:
            self._file.close()
        except (OSError, RuntimeError):
            pass
        self._closed = True
        self.partial.unlink(missing_ok=True)
        raise EpisodeStorageError(self.partial, f"cannot be written: {storage_hint(exc)} ({h5_reason(exc)}); "
                                  f"nothing was recorded and no file is left") from None

    def _init_file(self) -> None:
        f, m = self._file, self.meta
        f.attrs.update({"schema": SCHEMA, "fps": float(m.fps), "sim": bool(m.sim), "object": m.object,
                        "object_kind": m.object_kind, "robot": m.robot, "state_space": m.state_space,
                        "notes": m.notes, "extra": self._extra_json, "n_frames": 0,
                        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")})
        images = f.create_group("observations/images")
        crcs = f.create_group(IMAGE_CRC_GROUP)
        for cam, codec in self.codecs.items():
            ds = images.create_dataset(cam, shape=(0,), maxshape=(None,), chunks=(64,),
                                       dtype=h5py.vlen_dtype(np.uint8))
            ds.attrs.update({"codec": codec.codec, "jpeg_quality": codec.jpeg_quality, "png_level": codec.png_level,
                             "channels": 3, "color_order": "RGB", "width": 0, "height": 0})
            crcs.create_dataset(cam, shape=(0,), maxshape=(None,), chunks=(256,), dtype="u4", **CHECKED)
        f.create_dataset("events", shape=(0,), maxshape=(None,), chunks=(64,), dtype=h5py.string_dtype())
        f.create_dataset(EVENTS_CRC, shape=(0,), maxshape=(None,), chunks=(64,), dtype="u4", **CHECKED)
        for ds_path, shape in [*REQUIRED_DATASETS.values(), (TIMESTAMPS_DATASET, ())]:
            f.create_dataset(ds_path, shape=(0,) + shape, maxshape=(None,) + shape, dtype="f8",
                             chunks=(128,) + shape, fillvalue=np.nan, **CHECKED)
            self._register(ds_path, shape)

    def _register(self, ds_path: str, shape: tuple[int, ...]) -> None:
        """Start buffering a per-frame dataset (NaN rows for frames before it appeared)."""
        self._shapes[ds_path] = shape
        self._rows[ds_path] = [None] * (self._n - self._n_flushed)

    # -- appending ----------------------------------------------------------------------
    def _image(self, camera: str, image: Any) -> np.ndarray:
        return check_frame_image(camera, image, self._image_shapes.get(camera))

    def _vector(self, name: str, value: Any, shape: tuple[int, ...], quaternions: bool) -> np.ndarray:
        return check_frame_vector(name, value, shape, quaternions)

    def _free(self, group: str, data: dict | None) -> dict[str, np.ndarray]:
        """Validate a ``sim``/``predictions`` dict into dataset path -> float array."""
        return check_free_group(group, data, self._shapes)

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
        if self._failure is not None:
            raise EpisodeStorageError(self.partial, f"the writer failed earlier: {self._failure}")
        if self._closed:
            raise EpisodeError(self.partial, "append() after close()")
        images = {"top": self._image("top", top), "tactile": self._image("tactile", tactile)}
        cart = self.meta.state_space == "cartesian"
        rows: dict[str, np.ndarray] = {}
        values = {"ee_pose": ee_pose, "joint_positions": joint_positions, "gripper": gripper, "qpos": qpos,
                  "action": action}
        for name, (ds_path, shape) in REQUIRED_DATASETS.items():
            quats = name == "ee_pose" or (cart and name in ("qpos", "action"))
            rows[ds_path] = self._vector(name, values[name], shape, quats)
        for name, value in (("action_cartesian", action_cartesian), ("action_joint", action_joint)):
            if value is not None:
                ds_path, shape = OPTIONAL_DATASETS[name]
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
        rows[TIMESTAMPS_DATASET] = np.array(t)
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
        now = time.monotonic()
        if self._pending_since is None:
            self._pending_since = now
        if pending >= self.flush_every or self._n_flushed == 0 or now - self._pending_since >= self.flush_interval_s:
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
        self._events.append(dumps_json({"time_s": float(time_s), "kind": str(kind), "message": str(message), **data},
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
        g.create_dataset("tactile_reference", data=a, compression="gzip", compression_opts=1, **CHECKED)
        g["tactile_reference"].attrs["color_order"] = "RGB"

        def store() -> None:
            reseal_attrs(self._file, self._seal, {"/calibration/tactile_reference": ["color_order"]})
            self._file.flush()

        self._guarded(store)

    def set_outcome(self, outcome: dict) -> None:
        """Set the run's outcome (a JSON-able dict: ``outcome``, ``completion_ratio``...)."""
        if not isinstance(outcome, dict):
            raise InputError("outcome", "a dict", type(outcome).__name__)
        dumps_json(outcome, "outcome")
        self._outcome = dict(outcome)

    def __len__(self) -> int:
        return self._n

    # -- writing ------------------------------------------------------------------------
    def _guarded(self, write: "Callable[[], Any]") -> None:
        """Run a write to the file; on an OSError close it and raise EpisodeStorageError.

        The frames flushed before stay in the ``.partial`` (``vitac episode recover``); a
        ``.partial`` that holds no frame yet is removed.
        """
        try:
            write()
        except (OSError, RuntimeError) as exc:  # h5py raises either for a failed write
            kept = self._n_flushed
            try:
                self._file.close()
            except (OSError, RuntimeError):
                pass
            self._closed = True
            self._stop_pool()
            if kept == 0:
                self.partial.unlink(missing_ok=True)
                what = "no frame had been written; the .partial is removed"
            else:
                what = (f"the {kept} frames flushed before stay in it (`vitac episode recover` keeps those "
                        f"that read back whole)")
            self._failure = f"write failed: {storage_hint(exc)} ({h5_reason(exc)})"
            raise EpisodeStorageError(self.partial, f"{self._failure}; {what}") from None

    def flush(self, wait: bool = True) -> None:
        """Write the buffered frames and events to the ``.partial`` file and flush it to disk.

        Args:
            wait: wait for background image encodes. With ``wait=False`` (what :meth:`append`
                uses) only the leading frames whose images are encoded are written, so the
                caller's thread never waits for an encoder.

        Raises:
            EpisodeStorageError: the write failed (disk full, read-only); the writer is closed.
        """
        if self._closed:
            return
        n0 = self._n_flushed
        k = self._n - n0
        if not wait and self._pool is not None:
            k = 0
            while k < self._n - n0 and all(not isinstance(b[k], Future) or b[k].done() for b in self._images.values()):
                k += 1
            if k == 0 and not self._events:
                return
        self._guarded(lambda: self._write(n0, k))

    def _write(self, n0: int, k: int) -> None:
        """Write frames ``n0 .. n0 + k`` and the buffered events, seal the attributes, flush."""
        f = self._file
        n1 = n0 + k
        changed: dict[str, list[str]] = {"/": ["n_frames"]}
        if k:
            for cam, bufs in self._images.items():
                ds = f["observations/images"][cam]
                if ds.attrs["width"] == 0 and cam in self._image_shapes:
                    h, w = self._image_shapes[cam]
                    ds.attrs["height"], ds.attrs["width"] = h, w
                    changed[ds.name] = ["height", "width"]
                coded = [buf.result() if isinstance(buf, Future) else buf for buf in bufs[:k]]
                ds.resize((n1,))
                for i, data in enumerate(coded):
                    ds[n0 + i] = data
                crc = f[f"{IMAGE_CRC_GROUP}/{cam}"]
                crc.resize((n1,))
                crc[n0:n1] = np.array([crc32(data) for data in coded], dtype=np.uint32)
                del bufs[:k]
            for ds_path, buf in self._rows.items():
                shape = self._shapes[ds_path]
                if ds_path not in f:
                    f.create_dataset(ds_path, shape=(n0,) + shape, maxshape=(None,) + shape, dtype="f8",
                                     chunks=(128,) + shape, fillvalue=np.nan, **CHECKED)
                block = np.full((k,) + shape, np.nan)
                for i, row in enumerate(buf[:k]):
                    if row is not None:
                        block[i] = row
                ds = f[ds_path]
                ds.resize((n1,) + shape)
                ds[n0:n1] = block
                del buf[:k]
                if ds_path == TIMESTAMPS_DATASET:
                    f.attrs["duration_s"] = float(block[-1] + 1.0 / self.meta.fps)
                    changed["/"].append("duration_s")
            self._n_flushed = n1
            self._pending_since = time.monotonic() if self._n > n1 else None
        if self._events:
            ds, crc = f["events"], f[EVENTS_CRC]
            e0 = ds.shape[0]
            ds.resize((e0 + len(self._events),))
            ds[e0:] = self._events
            crc.resize((e0 + len(self._events),))
            crc[e0:] = np.array([crc32(e.encode("utf-8", "surrogatepass")) for e in self._events], dtype=np.uint32)
            self._events.clear()
        f.attrs["n_frames"] = n1
        if self._outcome is not None:
            f.attrs["outcome"] = dumps_json(self._outcome, "outcome")
            changed["/"].append("outcome")
        reseal_attrs(f, self._seal, changed)
        f.flush()

    def close(self) -> Path:
        """Flush, write the closing mark, and rename to the final name; returns it. Idempotent.

        Raises:
            EpisodeStorageError: a write or the rename failed (the ``.partial`` keeps what was flushed).
        """
        if self._final is not None:
            return self._final
        if self._closed:
            raise EpisodeError(self.partial, "writer was discarded or abandoned; it cannot be finalised")
        self.flush()

        def finish() -> None:
            self._file.attrs["complete"] = True
            reseal_attrs(self._file, self._seal, {"/": ["complete"]})
            self._file.flush()
            self._file.close()

        self._guarded(finish)
        self._closed = True
        self._stop_pool()
        try:
            fsync_file(self.partial)
            os.replace(self.partial, self.path)
            fsync_dir(self.path.parent)
        except OSError as exc:
            raise EpisodeStorageError(self.partial, f"cannot be finalised as {self.path.name}: "
                                      f"{storage_hint(exc)} ({exc.strerror or exc})") from None
        self._final = self.path
        refresh_entry(self.path)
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
            try:
                kept = self.abandon()
            except EpisodeStorageError as storage:  # keep the block's own exception the one raised
                log.error("%s", storage)
                return
            log.warning("episode writer left %s unfinished after %s; `vitac episode recover` finalises it",
                        kept, exc_type.__name__)
