"""Maintenance of episode files in place: atomic updates, labels, listing and crash recovery."""
from __future__ import annotations

import contextlib
import datetime as _dt
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from vitac.runtime.episode.codec import dumps_json
from vitac.runtime.episode.files import frame_datasets, fsync_dir, fsync_file, open_h5
from vitac.runtime.episode.reader import Episode
from vitac.runtime.episode.schema import (EPISODE_SUFFIXES, PARTIAL_SUFFIX, TIMESTAMPS_DATASET, Labels,
                                          check_schema)
from vitac.runtime.errors import EpisodeError, InputError

__all__ = ["update_episode", "write_labels", "list_episodes", "recover"]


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
            fsync_file(tmp)
            os.replace(tmp, path)
            fsync_dir(path.parent)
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
    info = dumps_json(labels.info, "labels.info")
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
    f = open_h5(path, "r+")
    try:
        check_schema(f, path)
        if bool(f.attrs.get("complete", False)):
            raise EpisodeError(path, "is already complete; nothing to recover")
        datasets = frame_datasets(f)
        n = min((ds.shape[0] for ds in datasets.values()), default=0)
        for ds in datasets.values():
            if ds.shape[0] != n:
                ds.resize((n,) + ds.shape[1:])
        fps = float(f.attrs.get("fps", 30.0))
        ts = f[TIMESTAMPS_DATASET][:n] if TIMESTAMPS_DATASET in f else np.zeros(0)
        f.attrs["n_frames"] = n
        f.attrs["duration_s"] = float(ts[-1] + 1.0 / fps) if n else 0.0
        ev = f["events"]
        ev.resize((ev.shape[0] + 1,))
        ev[-1] = dumps_json({"time_s": f.attrs["duration_s"], "kind": "recovered",
                         "message": f"recovered from {path.name}: {n} frames kept"}, "event")
        f.attrs["recovered"] = True
        f.attrs["complete"] = True
    finally:
        f.close()
    fsync_file(path)
    os.replace(path, out)
    fsync_dir(out.parent)
    return out
