"""The index of an episodes directory: one summary per file, kept up to date, so listing opens no file.

``<directory>/.vitac-index.json`` holds, per file name, the file's identity (size, mtime in
[ns], inode) and its summary (:class:`IndexEntry`: object, frames, fps, duration, outcome,
the person's outcome label, or the error that made it unreadable). :func:`list_index`
stats every episode file and opens only those whose identity changed since they were
indexed (new, relabelled, replaced), once each; the writer
(:meth:`~vitac.runtime.episode.writer.EpisodeWriter.close`) and in-place updates
(:func:`~vitac.runtime.episode.maintenance.update_episode`) refresh their file's entry at
once where the directory has an index. Opening checks every checksum of the numeric data and the attributes
(:mod:`vitac.runtime.episode.reader`), so a corrupt file is indexed with its one-line error
(and logged once) instead of breaking the listing; images are checked when read.

The index is a cache: it is written atomically (temporary file + ``os.replace``), rebuilt
when missing or unreadable, and not written at all where the directory is read-only (the
listing still answers, opening what it must).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
import threading
from pathlib import Path
from typing import Any

from vitac.runtime.atomic_files import write_text_atomic
from vitac.runtime.episode.reader import Episode
from vitac.runtime.episode.schema import EPISODE_SUFFIXES
from vitac.runtime.errors import EpisodeError, VitacError

__all__ = ["INDEX_NAME", "IndexEntry", "list_index", "refresh_entry", "summarise_file"]

log = logging.getLogger(__name__)

#: File name of the index inside an episodes directory (hidden: never listed as an episode).
INDEX_NAME = ".vitac-index.json"
INDEX_VERSION = 1
#: Root attribute of a person's outcome label (:mod:`vitac.runtime.evaluation.outcome_label`).
_LABEL_ATTR = "outcome_label"

_locks: dict[Path, threading.Lock] = {}
_locks_guard = threading.Lock()


@dataclasses.dataclass(frozen=True)
class IndexEntry:
    """What the index knows of one episode file.

    Attributes:
        path: the file. stamp: ``(size [bytes], mtime [ns], inode)`` when it was summarised.
        object, frames, fps, duration_s, outcome, label, complete: its summary (None when unreadable).
        error: why it cannot be read (one line naming the dataset and what failed), else None.
    """

    path: Path
    stamp: tuple[int, int, int]
    object: str | None = None
    frames: int | None = None
    fps: float | None = None
    duration_s: float | None = None
    outcome: dict[str, Any] | None = None
    label: dict[str, Any] | None = None
    complete: bool | None = None
    error: str | None = None

    @property
    def id(self) -> str:
        """The episode id: the file name without its extension."""
        return self.path.stem

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("path")
        d["stamp"] = list(self.stamp)
        return d


def _stamp(st: os.stat_result) -> tuple[int, int, int]:
    return int(st.st_size), int(st.st_mtime_ns), int(st.st_ino)


def _json_or_none(text: str, what: str, path: Path) -> dict[str, Any] | None:
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise EpisodeError(path, f"root attribute {what!r} is not JSON: {exc}") from None
    return value if isinstance(value, dict) else None


def summarise_file(path: str | Path, stamp: tuple[int, int, int] | None = None) -> IndexEntry:
    """Open ``path`` once (every numeric checksum checked) and summarise it; never raises for a bad file."""
    path = Path(path)
    if stamp is None:
        try:
            stamp = _stamp(path.stat())
        except OSError:
            stamp = (0, 0, 0)
    try:
        with Episode.open(path) as ep:
            raw = ep.root_attrs.get(_LABEL_ATTR)
            label = None if raw is None else _json_or_none(
                raw.decode() if isinstance(raw, bytes) else str(raw), _LABEL_ATTR, path)
            return IndexEntry(path=path, stamp=stamp, object=ep.meta.object, frames=len(ep), fps=ep.meta.fps,
                              duration_s=len(ep) / ep.meta.fps, outcome=ep.outcome, label=label,
                              complete=ep.complete)
    except VitacError as exc:
        reason = getattr(exc, "reason", None) or str(exc)
        log.warning("episode file %s skipped: %s", path, reason)
        return IndexEntry(path=path, stamp=stamp, error=reason)


def _lock(directory: Path) -> threading.Lock:
    with _locks_guard:
        return _locks.setdefault(directory.resolve(), threading.Lock())


#: directory -> (index file stamp, its entries): the last index read or written by this process
_memo: dict[Path, tuple[tuple[int, int, int], dict[str, dict[str, Any]]]] = {}
#: directory -> file name -> the last IndexEntry built for it (reused while its stamp holds)
_built: dict[Path, dict[str, IndexEntry]] = {}


def _load(directory: Path) -> dict[str, dict[str, Any]]:
    index = directory / INDEX_NAME
    try:
        stamp = _stamp(index.stat())
        memo = _memo.get(directory)
        if memo is not None and memo[0] == stamp:
            return dict(memo[1])
        doc = json.loads(index.read_text())
        if isinstance(doc, dict) and doc.get("version") == INDEX_VERSION and isinstance(doc.get("entries"), dict):
            _memo[directory] = (stamp, doc["entries"])
            return dict(doc["entries"])
    except FileNotFoundError:
        pass
    except (OSError, ValueError) as exc:
        log.warning("episode index %s is unreadable (%s); rebuilding it", directory / INDEX_NAME, exc)
    return {}


def _save(directory: Path, entries: dict[str, dict[str, Any]]) -> None:
    """Write the index atomically; a read-only or full directory only costs the cache."""
    try:
        write_text_atomic(directory / INDEX_NAME, json.dumps(
            {"version": INDEX_VERSION, "entries": entries}, separators=(",", ":"),
            allow_nan=True, default=str), durable=False)  # outcomes may hold NaN; Python reads it back
        _memo[directory] = (_stamp((directory / INDEX_NAME).stat()), dict(entries))
    except (OSError, ValueError) as exc:  # the helper removed its temporary file
        log.debug("episode index of %s not written: %s", directory, exc)


def _from_json(path: Path, d: dict[str, Any]) -> IndexEntry:
    fields = {f.name for f in dataclasses.fields(IndexEntry)} - {"path", "stamp"}
    return IndexEntry(path=path, stamp=tuple(d["stamp"]), **{k: d.get(k) for k in fields})


def list_index(directory: str | Path) -> list[IndexEntry]:
    """The entries of every complete-named episode file in ``directory``, sorted by name.

    Files whose size, mtime or inode changed since they were indexed are opened (once) and
    re-summarised; the others cost one ``stat``. Unreadable files are entries with ``error``.

    Raises:
        EpisodeError: ``directory`` is not a directory.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise EpisodeError(directory, "is not a directory")
    with _lock(directory):
        cached = _load(directory)
        built = _built.setdefault(directory, {})
        entries: dict[str, dict[str, Any]] = {}
        out: list[IndexEntry] = []
        changed = False
        with os.scandir(directory) as it:
            found = sorted((e for e in it if not e.name.startswith(".") and os.path.splitext(e.name)[1]
                            in EPISODE_SUFFIXES), key=lambda e: e.name)
        for e in found:
            try:
                if not e.is_file():
                    continue
                stamp = _stamp(e.stat())
            except OSError:  # removed while listing
                continue
            old = cached.get(e.name)
            entry = None
            if old is not None and tuple(old.get("stamp", ())) == stamp:
                entry = built.get(e.name)
                if entry is None or entry.stamp != stamp:
                    try:
                        entry = _from_json(directory / e.name, old)
                    except (KeyError, TypeError, ValueError):
                        entry = None
            if entry is None:
                entry, changed = summarise_file(directory / e.name, stamp), True
                entries[e.name] = entry.to_json()
            else:
                entries[e.name] = old
            built[e.name] = entry
            out.append(entry)
        for name in set(built) - set(entries):
            del built[name]
        if changed or set(entries) != set(cached):
            _save(directory, entries)
        return out


def refresh_entry(path: str | Path, *, create: bool = False) -> IndexEntry | None:
    """Re-summarise one file into its directory's index (after it was written or updated).

    Only where the directory has an index already (it was listed: the daemon's episodes
    directory) unless ``create``; a directory nobody lists gets no index file. Never raises:
    a failure costs only the cache (the next listing re-reads the file). Returns the entry,
    or None when nothing was indexed.
    """
    path = Path(path)
    directory = path.parent
    if not create and not (directory / INDEX_NAME).exists():
        return None
    try:
        with _lock(directory):
            entry = summarise_file(path)
            entries = _load(directory)
            entries[path.name] = entry.to_json()
            _save(directory, entries)
            return entry
    except (OSError, VitacError) as exc:
        log.debug("episode index entry of %s not refreshed: %s", path, exc)
        return None
