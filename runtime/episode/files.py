"""Episode files on disk: opening HDF5 with clear errors, the per-frame datasets, durable renames,
the episodes directory's checks and the quarantine of files that cannot be made whole.

Helpers shared by the writer, the reader and the maintenance functions of
:mod:`vitac.runtime.episode`; not part of its public interface.
"""
from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Any

import h5py

from vitac.runtime.errors import ConfigError, EpisodeCorruptError, EpisodeError

__all__ = ["open_h5", "frame_datasets", "attr_str", "fsync_file", "fsync_dir", "check_episodes_dir",
           "quarantine", "QUARANTINE_DIR", "storage_hint"]

#: Sub-directory (of a file's directory) that :func:`quarantine` moves files into.
QUARANTINE_DIR = "quarantine"


def frame_datasets(f: h5py.File) -> dict[str, h5py.Dataset]:
    """Every per-frame dataset (first axis = frame) by path; ``/events`` (and its checksums) is not one."""
    out: dict[str, h5py.Dataset] = {}

    def visit(name: str, obj: Any) -> None:
        if (isinstance(obj, h5py.Dataset) and name not in ("events", "checksums/events")
                and not name.startswith("calibration/")):
            out[name] = obj

    f.visititems(visit)
    return out


def open_h5(path: Path, mode: str, locking: bool | None = None) -> h5py.File:
    """Open ``path`` as HDF5; EpisodeError saying why not (missing, not HDF5, locked, corrupt)."""
    if not path.exists():
        raise EpisodeError(path, "does not exist")
    if not path.is_file():
        raise EpisodeError(path, "is not a file")
    if path.stat().st_size == 0:
        raise EpisodeCorruptError(path, "is empty (0 bytes: its writer never wrote to it, e.g. a full disk)")
    if not h5py.is_hdf5(path):
        raise EpisodeCorruptError(path, "is not an HDF5 file (no HDF5 signature: corrupt, or not an episode)")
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
        raise EpisodeCorruptError(path, f"cannot be opened as HDF5 (truncated or corrupt?): {exc}") from None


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



def storage_hint(exc: BaseException | str) -> str:
    """Why a write failed, in words a person can act on (disk full, read-only, permissions)."""
    text = str(exc)
    code = getattr(exc, "errno", None)
    if code in (errno.ENOSPC, errno.EDQUOT) or "No space left" in text or "quota" in text.lower():
        return "the disk is full (free space in the episodes directory)"
    if code == errno.EFBIG or "File too large" in text:
        return "the file size limit was reached (disk full or a file-size limit)"
    if (code in (errno.EROFS, errno.EACCES, errno.EPERM) or "Read-only file system" in text
            or "ermission denied" in text):
        return "the episodes directory is read-only or not writable by this user"
    return "an I/O error"


def check_episodes_dir(path: str | Path, *, create: bool = True, field: str = "episodes_dir",
                       file: str | Path | None = None) -> Path:
    """Make sure ``path`` can hold episode files; returns it.

    Args:
        path: the episodes directory.
        create: create it (and its parents) when missing and check that this user may write
            it; False (``--check-config``, which changes nothing and may run as another user
            than the daemon's) only checks that neither it nor a parent is a file.
        field: the config field named in errors.
        file: the config file named in errors.

    Raises:
        ConfigError: ``path`` (or a parent) is a file, or (with ``create``) it cannot be created or
            is not writable.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(field, str(path), "is a file, not a directory (episodes are written into a directory)", file)
    if not path.exists():
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise ConfigError(field, str(path), f"cannot be created: {str(parent)!r} is a file, not a directory", file)
        if not create:
            return path
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(field, str(path), f"cannot be created: {exc.strerror or exc}", file) from None
    if create and not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError(field, str(path), "is not writable by this user (episodes could not be recorded)", file)
    return path


def quarantine(path: str | Path) -> Path:
    """Move ``path`` aside into ``quarantine/`` beside it (nothing is deleted); returns the new name.

    An existing name there gets a numeric suffix. Raises EpisodeError when the move fails.
    """
    path = Path(path)
    qdir = path.parent / QUARANTINE_DIR
    try:
        qdir.mkdir(exist_ok=True)
        target, k = qdir / path.name, 1
        while target.exists():
            target, k = qdir / f"{path.name}.{k}", k + 1
        os.replace(path, target)
    except OSError as exc:
        raise EpisodeError(path, f"cannot be moved to {str(qdir)!r}: {exc.strerror or exc}") from None
    fsync_dir(qdir)
    fsync_dir(path.parent)
    return target
