"""Episode: the reader of one episode file, arrays loaded on open, images decoded on demand.

Every checksum the file carries (:mod:`vitac.runtime.episode.integrity`) is checked: the
attributes' and the numeric datasets' (Fletcher-32) on open, each image's CRC32 when its bytes
are read. A failure is an :class:`~vitac.runtime.errors.EpisodeCorruptError` naming the file,
the dataset (and frame) and what failed; files written before checksums read unchecked.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from vitac.runtime.episode.codec import decode_image
from vitac.runtime.episode.files import attr_str, frame_datasets, open_h5
from vitac.runtime.episode.integrity import (EVENTS_CRC, IMAGE_CRC_GROUP, check_crc, h5_reason, read_dataset,
                                             verify_attrs)
from vitac.runtime.episode.schema import (CAMERAS, REQUIRED_DATASETS, TIMESTAMPS_DATASET, EpisodeMeta, Labels,
                                          check_schema)
from vitac.runtime.errors import EpisodeCorruptError, EpisodeError, InputError

__all__ = ["Episode"]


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
        labels: :class:`~vitac.runtime.episode.schema.Labels` or None. sim, predictions: key -> ``(T, ...)``.
        outcome: dict or None. events: list of dicts.
        tactile_reference: RGB uint8 ``(H, W, 3)`` untouched-gel frame, or None.
    """

    def __init__(self, path: Path, file: h5py.File, n_frames: int, complete: bool,
                 attrs: dict[str, dict[str, Any]] | None = None):
        self.path, self._file, self._n, self.complete = path, file, n_frames, complete
        f = file
        #: object path -> its attributes, read once (by :func:`verify_attrs` on open)
        self._attrs = attrs if attrs is not None else {"/": dict(f.attrs.items())}
        root = self._attrs["/"]

        def text(key: str, default: str = "") -> str:
            v = root.get(key, default)
            return v.decode() if isinstance(v, bytes) else str(v)

        try:
            self.meta = EpisodeMeta(
                fps=float(root["fps"]), sim=bool(root["sim"]), object=text("object"),
                object_kind=text("object_kind"), robot=text("robot", "yumi"),
                state_space=text("state_space", "cartesian"), notes=text("notes"),
                extra=json.loads(text("extra", "{}")))
        except KeyError as exc:
            raise EpisodeError(path, f"root attribute {exc.args[0]!r} is missing") from None
        except (ValueError, TypeError) as exc:
            raise EpisodeError(path, f"root attributes do not form a valid EpisodeMeta: {exc}") from None
        n = n_frames

        def arr(ds_path: str) -> np.ndarray:
            return np.asarray(read_dataset(f, ds_path, path, n), dtype=float)

        self.ee_pose = arr("observations/ee_pose")
        self.joint_positions = arr("observations/joint_positions")
        self.gripper = arr("observations/gripper")
        self.qpos = arr("observations/qpos")
        self.action = arr("action")
        self.timestamps = arr(TIMESTAMPS_DATASET)
        self.action_cartesian = arr("action_raw/cartesian") if "action_raw/cartesian" in f else None
        self.action_joint = arr("action_raw/joint") if "action_raw/joint" in f else None
        self.sim = {k: arr(f"sim/{k}") for k in f["sim"]} if "sim" in f else {}
        self.predictions = {k: arr(f"predictions/{k}") for k in f["predictions"]} if "predictions" in f else {}
        try:
            self.outcome = json.loads(text("outcome")) if "outcome" in root else None
        except ValueError as exc:
            raise EpisodeError(path, f"root attribute 'outcome' is not JSON: {exc}") from None
        self.events = self._read_events()
        self.labels = self._read_labels()
        ref = "calibration/tactile_reference"
        self.tactile_reference: np.ndarray | None = (np.asarray(read_dataset(f, ref, path), dtype=np.uint8)
                                                     if ref in f else None)
        self._image_datasets = {cam: f["observations/images"][cam] for cam in f["observations/images"]}
        self._cameras = {cam: self._attrs.get(ds.name) or dict(ds.attrs) for cam, ds in self._image_datasets.items()}
        #: camera -> (T,) stored CRC32 of each coded image (absent in files written before checksums)
        self._image_crcs = {cam: read_dataset(f, f"{IMAGE_CRC_GROUP}/{cam}", path, n)
                            for cam in self._image_datasets if f"{IMAGE_CRC_GROUP}/{cam}" in f}

    def _read_events(self) -> list[dict[str, Any]]:
        f, path = self._file, self.path
        raw = read_dataset(f, "events", path)
        texts = [e.decode("utf-8", "surrogateescape") if isinstance(e, bytes) else str(e) for e in raw]
        if EVENTS_CRC in f:
            crcs = read_dataset(f, EVENTS_CRC, path)
            if len(crcs) != len(texts):
                raise EpisodeCorruptError(path, f"/events has {len(texts)} entries but /{EVENTS_CRC} {len(crcs)}")
            for i, (text, crc) in enumerate(zip(texts, crcs)):
                check_crc(np.frombuffer(text.encode("utf-8", "surrogateescape"), np.uint8), int(crc),
                          f"dataset /events[{i}]", path)
        try:
            return [json.loads(t) for t in texts]
        except ValueError as exc:
            raise EpisodeError(path, f"/events is malformed: {exc}") from None

    def _read_labels(self) -> Labels | None:
        f = self._file
        if "labels" not in f:
            return None
        g = f["labels"]

        def read(name: str) -> np.ndarray:
            return read_dataset(f, f"labels/{name}", self.path)

        try:
            return Labels(contact_uv=read("contact_uv"), completion=read("completion"),
                          centre_weight=read("centre_weight"),
                          contact_world=read("contact_world") if "contact_world" in g else None,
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
            EpisodeCorruptError: (an EpisodeError) truncated, or an attribute or dataset
                fails its checksum; the message names it.
        """
        path = Path(path)
        # a partial may be a live recording: read it without HDF5's file lock (best effort)
        f = open_h5(path, "r", locking=False if allow_partial else None)
        try:
            return cls._open(path, f, allow_partial)
        except EpisodeError:
            f.close()
            raise
        except (OSError, KeyError, RuntimeError) as exc:  # HDF5 metadata that cannot be read back
            f.close()
            raise EpisodeCorruptError(path, f"HDF5 structure cannot be read (corrupt or truncated): "
                                      f"{h5_reason(exc)}") from None
        except BaseException:
            f.close()
            raise

    @classmethod
    def _open(cls, path: Path, f: h5py.File, allow_partial: bool) -> "Episode":
        """:meth:`open` on an open HDF5 file (which the caller closes on an error)."""
        check_schema(f, path)
        attrs = verify_attrs(f, path)
        complete = bool(attrs["/"].get("complete", False))
        if not complete and not allow_partial:
            raise EpisodeError(path, "has no closing mark: its writer never closed it (a crash or a recording "
                               "in progress); open it with allow_partial=True or finalise it with "
                               "`vitac episode recover`")
        datasets = frame_datasets(f)
        required = [p for p, _ in REQUIRED_DATASETS.values()] + [TIMESTAMPS_DATASET] + [f"observations/images/{c}"
                                                                           for c in CAMERAS]
        missing = [p for p in required if p not in datasets]
        if missing:
            raise EpisodeError(path, f"dataset(s) missing: {', '.join('/' + p for p in missing)}")
        lengths = {p: ds.shape[0] for p, ds in datasets.items()}
        if complete:
            n = int(attrs["/"].get("n_frames", lengths[TIMESTAMPS_DATASET]))
            bad = {p: k for p, k in lengths.items() if k != n}
            if bad:
                raise EpisodeError(path, f"datasets disagree with n_frames={n}: "
                                   + ", ".join(f"/{p} has {k}" for p, k in bad.items()))
        else:
            n = min(lengths.values())
        return cls(path, f, n, complete, attrs)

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
        return attr_str(self._file, "schema")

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
        return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in self._attrs["/"].items()}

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

    def has_image_checksums(self, camera: str) -> bool:
        """Whether ``camera``'s images carry a CRC32 each (files written before checksums do not)."""
        self._camera(camera)
        return camera in self._image_crcs

    def image_bytes(self, camera: str) -> np.ndarray:
        """``(T,)`` int: stored (compressed) bytes of each frame of ``camera``.

        Raises:
            EpisodeCorruptError: an image's bytes fail their CRC32 or cannot be read.
        """
        self._camera(camera)
        ds = self._image_datasets[camera]
        crcs = self._image_crcs.get(camera)
        out = np.zeros(self._n, dtype=np.int64)
        for a in range(0, self._n, 256):
            block = self._read_images(camera, slice(a, min(a + 256, self._n)))
            out[a:a + len(block)] = [x.size for x in block]
            if crcs is not None:  # the bytes are read anyway: check them
                for i, x in enumerate(block):
                    check_crc(x, crcs[a + i], f"dataset /{ds.name.lstrip('/')}[{a + i}]", self.path)
        return out

    def _read_images(self, camera: str, index: "int | slice") -> Any:
        try:
            return self._image_datasets[camera][index]
        except (OSError, RuntimeError, ValueError) as exc:
            raise EpisodeCorruptError(self.path, f"dataset /observations/images/{camera}[{index}]: cannot be read "
                                      f"(corrupt or truncated): {h5_reason(exc)}") from None

    def image_data(self, camera: str, index: int) -> np.ndarray:
        """Frame ``index`` of ``camera`` as stored: 1-D uint8 coded bytes (PNG/JPEG file bytes, or
        raw RGB for ``raw``; :meth:`image_codec` says which), CRC32-checked, not decoded.

        Raises:
            InputError: unknown camera or index out of range.
            EpisodeCorruptError: its bytes fail their CRC32 or cannot be read.
        """
        self._camera(camera)
        i = int(index) + (self._n if int(index) < 0 else 0)
        if not 0 <= i < self._n:
            raise InputError("index", f"a frame index in [0, {self._n})", repr(index))
        data = np.asarray(self._read_images(camera, i), dtype=np.uint8)
        crcs = self._image_crcs.get(camera)
        if crcs is not None:
            check_crc(data, crcs[i], f"dataset /observations/images/{camera}[{i}]", self.path)
        return data

    def image(self, camera: str, index: int) -> np.ndarray:
        """Frame ``index`` of ``camera`` as RGB uint8 ``(H, W, 3)``.

        Raises:
            InputError: unknown camera or index out of range.
            EpisodeError: the stored image cannot be decoded.
            EpisodeCorruptError: its bytes fail their CRC32 or cannot be read.
        """
        a = self._camera(camera)
        i = int(index)
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise InputError("index", f"a frame index in [0, {self._n})", repr(index))
        if not self._file.id.valid:
            raise EpisodeError(self.path, "is closed")
        data = self._read_images(camera, i)
        crcs = self._image_crcs.get(camera)
        if crcs is not None:
            check_crc(data, crcs[i], f"dataset /observations/images/{camera}[{i}]", self.path)
        return decode_image(data, str(a["codec"]), int(a["height"]), int(a["width"]),
                       f"/observations/images/{camera}[{i}]", self.path)

    def images(self, camera: str) -> np.ndarray:
        """All frames of ``camera``: RGB uint8 ``(T, H, W, 3)``."""
        h, w = self.image_size(camera)
        out = np.empty((self._n, h, w, 3), dtype=np.uint8)
        for i in range(self._n):
            out[i] = self.image(camera, i)
        return out
