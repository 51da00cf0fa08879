"""Episode: the reader of one episode file, arrays loaded on open, images decoded on demand."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from vitac.runtime.episode.codec import decode_image
from vitac.runtime.episode.files import attr_str, frame_datasets, open_h5
from vitac.runtime.episode.schema import (CAMERAS, REQUIRED_DATASETS, TIMESTAMPS_DATASET, EpisodeMeta, Labels,
                                          check_schema)
from vitac.runtime.errors import EpisodeError, InputError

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

    def __init__(self, path: Path, file: h5py.File, n_frames: int, complete: bool):
        self.path, self._file, self._n, self.complete = path, file, n_frames, complete
        f = file
        try:
            self.meta = EpisodeMeta(
                fps=float(f.attrs["fps"]), sim=bool(f.attrs["sim"]), object=attr_str(f, "object"),
                object_kind=attr_str(f, "object_kind"), robot=attr_str(f, "robot", "yumi"),
                state_space=attr_str(f, "state_space", "cartesian"), notes=attr_str(f, "notes"),
                extra=json.loads(attr_str(f, "extra", "{}")))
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
        self.timestamps = arr(TIMESTAMPS_DATASET)
        self.action_cartesian = arr("action_raw/cartesian") if "action_raw/cartesian" in f else None
        self.action_joint = arr("action_raw/joint") if "action_raw/joint" in f else None
        self.sim = {k: arr(f"sim/{k}") for k in f["sim"]} if "sim" in f else {}
        self.predictions = {k: arr(f"predictions/{k}") for k in f["predictions"]} if "predictions" in f else {}
        self.outcome = json.loads(attr_str(f, "outcome")) if "outcome" in f.attrs else None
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
        f = open_h5(path, "r", locking=False if allow_partial else None)
        try:
            check_schema(f, path)
            complete = bool(f.attrs.get("complete", False))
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
                n = int(f.attrs.get("n_frames", lengths[TIMESTAMPS_DATASET]))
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
        return decode_image(data, str(a["codec"]), int(a["height"]), int(a["width"]),
                       f"/observations/images/{camera}[{i}]", self.path)

    def images(self, camera: str) -> np.ndarray:
        """All frames of ``camera``: RGB uint8 ``(T, H, W, 3)``."""
        h, w = self.image_size(camera)
        out = np.empty((self._n, h, w, 3), dtype=np.uint8)
        for i in range(self._n):
            out[i] = self.image(camera, i)
        return out
