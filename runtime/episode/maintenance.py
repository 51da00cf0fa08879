"""Maintenance of episode files in place: atomic updates, labels, listing, verification and crash recovery.

Whatever changes a file here reseals its attribute checksums
(:func:`~vitac.runtime.episode.integrity.seal_attrs`), writes new datasets with Fletcher-32
and refreshes the directory's index (:mod:`vitac.runtime.episode.index`).
"""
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
from vitac.runtime.episode.files import (frame_datasets, fsync_dir, fsync_file, open_h5, quarantine,
                                         storage_hint)
from vitac.runtime.episode.index import refresh_entry
from vitac.runtime.episode.integrity import (CHECKED, EVENTS_CRC, IMAGE_CRC_GROUP, check_crc, crc32, h5_reason,
                                             seal_attrs, verify_attrs)
from vitac.runtime.episode.reader import Episode
from vitac.runtime.episode.schema import EPISODE_SUFFIXES, PARTIAL_SUFFIX, TIMESTAMPS_DATASET, Labels, check_schema
from vitac.runtime.errors import EpisodeCorruptError, EpisodeError, EpisodeStorageError, InputError

__all__ = ["update_episode", "write_labels", "list_episodes", "recover", "verify_episode",
           "EpisodeQuarantinedError"]


class EpisodeQuarantinedError(EpisodeCorruptError):
    """:func:`recover` could not make a ``.partial`` whole and moved it aside.

    Attributes:
        quarantined: where the file is now (``quarantine/<name>`` beside it; nothing deleted).
    """

    def __init__(self, path: Path, quarantined: Path, why: str):
        self.quarantined = quarantined
        super().__init__(path, f"cannot be made whole ({why}); moved to {str(quarantined)!r}, nothing deleted")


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
        Episode.open(path).close()  # refuse partial / foreign / corrupt files before touching anything
        tmp = path.with_name(f".{path.name}.update-{os.getpid()}.tmp")
        try:
            try:
                shutil.copyfile(path, tmp)
                f = h5py.File(tmp, "r+")
            except (OSError, RuntimeError) as exc:
                raise EpisodeStorageError(path, f"cannot be updated: {storage_hint(exc)} ({h5_reason(exc)}); "
                                          f"the file is unchanged") from None
            with f:
                yield f
                seal_attrs(f)
            fsync_file(tmp)
            os.replace(tmp, path)
            fsync_dir(path.parent)
        finally:
            tmp.unlink(missing_ok=True)
    refresh_entry(path)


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
        checked = CHECKED if n else {}  # HDF5 cannot chunk (so cannot checksum) an empty dataset
        g.create_dataset("contact_uv", data=labels.contact_uv.astype(float), **checked)
        g.create_dataset("completion", data=labels.completion.astype(float), **checked)
        g.create_dataset("centre_weight", data=labels.centre_weight.astype(float), **checked)
        if labels.contact_world is not None:
            g.create_dataset("contact_world", data=labels.contact_world.astype(float), **checked)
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


def verify_episode(path: str | Path, *, allow_partial: bool = False) -> int:
    """Read back everything in an episode file; returns its frame count.

    Opening checks the attributes and every numeric dataset (Fletcher-32); then every image
    is checked against its CRC32 (decoded instead, in files written before image checksums).

    Raises:
        EpisodeCorruptError: something fails (the message names the dataset and frame).
        EpisodeError: the file is not a readable episode file at all.
    """
    with Episode.open(path, allow_partial=allow_partial) as ep:
        return _verify_images(ep)


def _verify_images(ep: Episode) -> int:
    for cam in ep.cameras:
        if ep.has_image_checksums(cam):
            ep.image_bytes(cam)  # reads every image's bytes and checks its CRC32
        else:
            for i in range(len(ep)):
                ep.image(cam, i)
    return len(ep)


def recover(path: str | Path, out: str | Path | None = None, *, overwrite: bool = False) -> Path:
    """Finalise a ``.partial`` episode left by a crash; returns the final file.

    The file is read back first (a ``.partial`` still being recorded is refused, not read):
    its attributes must pass their checksums, and the frames kept are the longest prefix
    whose every per-frame dataset and image reads back and passes its checksum (a write cut
    short by a full disk loses its last frames, not the file). Per-frame datasets are cut to
    that length, the closing mark is written with ``recovered = True`` and an event of kind
    ``recovered``, the result is read back in full once more and renamed to ``out``
    (default: ``path`` without ``.partial``). Frames after the last flush are lost. A file
    that cannot be made whole (empty, truncated HDF5 structures, a bad attribute) is moved
    to ``quarantine/`` beside it, nothing deleted, and :class:`EpisodeQuarantinedError` says so.

    Raises:
        EpisodeQuarantinedError: the file could not be made whole and was quarantined.
        EpisodeError: not a vitac episode, already complete, being recorded, or ``out`` exists.
        EpisodeStorageError: the closing mark cannot be written (disk full, read-only).
    """
    path = Path(path)
    if out is None:
        if not path.name.endswith(PARTIAL_SUFFIX):
            raise EpisodeError(path, f"recover() expects a '{PARTIAL_SUFFIX}' file or an explicit output name")
        out = path.with_name(path.name[: -len(PARTIAL_SUFFIX)])
    out = Path(out)
    if out.exists() and not overwrite:
        raise EpisodeError(out, "already exists (pass overwrite to replace it)")
    try:
        f = open_h5(path, "r+")  # takes HDF5's lock: a recording in progress is refused here
        try:
            check_schema(f, path)  # a foreign file is an error, not quarantined
            verify_attrs(f, path)
            if bool(f.attrs.get("complete", False)):
                raise EpisodeError(path, "is already complete; nothing to recover")
            n, why = _readable_frames(f, path)
            if n == 0 and why:
                raise EpisodeCorruptError(path, f"no frame reads back whole ({why})")
            _close_partial(f, path, n, why)
        finally:
            f.close()
        try:
            verify_episode(path)
        except EpisodeError as exc:  # modified by now: whatever fails, it is not whole
            raise EpisodeCorruptError(path, exc.reason) from None
    except EpisodeCorruptError as exc:
        raise EpisodeQuarantinedError(path, quarantine(path), exc.reason) from None
    except (OSError, KeyError, RuntimeError) as exc:  # HDF5 structures that fail to read or write back
        if not isinstance(exc, KeyError) and storage_hint(exc) != "an I/O error":
            raise EpisodeStorageError(path, f"cannot be finalised: {storage_hint(exc)} ({h5_reason(exc)})") from None
        raise EpisodeQuarantinedError(path, quarantine(path), f"HDF5 structure fails: {h5_reason(exc)}") from None
    fsync_file(path)
    os.replace(path, out)
    fsync_dir(out.parent)
    refresh_entry(out)
    return out


def _readable_frames(f: h5py.File, path: Path) -> tuple[int, str]:
    """The longest prefix of frames every per-frame dataset and image reads back whole, and why not more.

    Numeric datasets are read chunk by chunk (a Fletcher-32 failure drops its chunk and the
    rest), then each image up to there is read and checked against its CRC32.
    """
    datasets = frame_datasets(f)
    limit = min((ds.shape[0] for ds in datasets.values()), default=0)
    why = ""
    images = {name: ds for name, ds in datasets.items() if ds.dtype.kind == "O"}
    for name, ds in datasets.items():
        if name in images:
            continue
        step = ds.chunks[0] if ds.chunks else max(limit, 1)
        for a in range(0, limit, step):
            try:
                ds[a:min(a + step, limit)]
            except (OSError, RuntimeError, ValueError) as exc:
                limit, why = a, f"/{name} fails from frame {a}: {h5_reason(exc)}"
                break
    crcs = {name.rsplit("/", 1)[-1]: ds[:limit] for name, ds in datasets.items()
            if name.startswith(IMAGE_CRC_GROUP + "/")}
    for name, ds in images.items():
        cam = name.rsplit("/", 1)[-1]
        for i in range(limit):
            try:
                data = ds[i]
                if cam in crcs and i < len(crcs[cam]):
                    check_crc(data, crcs[cam][i], f"/{name}[{i}]", path)
            except (OSError, RuntimeError, ValueError, EpisodeCorruptError) as exc:
                limit, why = i, f"/{name}[{i}] fails: {getattr(exc, 'reason', None) or h5_reason(exc)}"
                break
    return limit, why


def _close_partial(f: h5py.File, path: Path, n: int, why: str = "") -> None:
    """Cut the per-frame datasets of an open ``.partial`` to ``n`` frames and write the closing mark."""
    datasets = frame_datasets(f)
    longest = max((ds.shape[0] for ds in datasets.values()), default=0)
    for ds in datasets.values():
        if ds.shape[0] != n:
            ds.resize((n,) + ds.shape[1:])
    fps = float(f.attrs.get("fps", 30.0))
    ts = f[TIMESTAMPS_DATASET][:n] if TIMESTAMPS_DATASET in f else np.zeros(0)
    f.attrs["n_frames"] = n
    f.attrs["duration_s"] = float(ts[-1] + 1.0 / fps) if n else 0.0
    message = f"recovered from {path.name}: {n} frames kept"
    if why:
        message += f", {longest - n} unreadable frame(s) after them dropped ({why})"
    event = dumps_json({"time_s": f.attrs["duration_s"], "kind": "recovered", "message": message}, "event")
    ev = f["events"]
    ev.resize((ev.shape[0] + 1,))
    ev[-1] = event
    if EVENTS_CRC in f:
        crc = f[EVENTS_CRC]
        crc.resize((ev.shape[0],))
        crc[-1] = crc32(event.encode("utf-8", "surrogatepass"))
    f.attrs["recovered"] = True
    f.attrs["complete"] = True
    seal_attrs(f)
