"""Episode files on disk: opening HDF5 with clear errors, the per-frame datasets, durable renames.

Helpers shared by the writer, the reader and the maintenance functions of
:mod:`vitac.runtime.episode`; not part of its public interface.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import h5py

from vitac.runtime.errors import EpisodeError

__all__ = ["open_h5", "frame_datasets", "attr_str", "fsync_file", "fsync_dir"]


def frame_datasets(f: h5py.File) -> dict[str, h5py.Dataset]:
    """Every per-frame dataset (first axis = frame) by path; ``/events`` is not one."""
    out: dict[str, h5py.Dataset] = {}

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset) and name != "events" and not name.startswith("calibration/"):
            out[name] = obj

    f.visititems(visit)
    return out


def open_h5(path: Path, mode: str, locking: bool | None = None) -> h5py.File:
    """Open ``path`` as HDF5; EpisodeError saying why not (missing, not HDF5, locked, corrupt)."""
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


def attr_str(f: h5py.File, key: str, default: str = "") -> str:
    """Root attribute ``key`` of ``f`` as a str (``default`` when absent)."""
    v = f.attrs.get(key, default)
    return v.decode() if isinstance(v, bytes) else str(v)


def fsync_dir(directory: Path) -> None:
    """Flush a directory entry to disk (after a rename), where the platform allows it."""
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


def fsync_file(path: Path) -> None:
    """Flush a file's contents to disk."""
    with open(path, "rb+") as f:
        os.fsync(f.fileno())

