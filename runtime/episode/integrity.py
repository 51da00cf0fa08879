"""Checksums of episode files, written by every writer and checked on every read.

What carries which checksum (files without them, written before, still read unchecked):

- every numeric per-frame dataset, the labels and the tactile reference: HDF5's Fletcher-32
  filter (``fletcher32=True``), checked by HDF5 itself on each chunk read; a failure is an
  ``OSError`` that :func:`read_dataset` turns into :class:`EpisodeCorruptError` naming the
  dataset;
- the coded images (variable-length data, which HDF5 cannot filter): a CRC32 per frame in
  ``/checksums/images/<camera>`` ``(T,)`` uint32 (itself Fletcher-32), checked whenever an
  image's bytes are read (:func:`check_crc`);
- the events (variable-length strings): a CRC32 per event in ``/checksums/events`` ``(E,)``;
- every attribute of every object: a CRC32 per attribute in the root attribute
  :data:`ATTRS_ATTR` (JSON ``{object path: {attribute: crc}}``), resealed by every writer
  after it changes attributes (:func:`seal_attrs`) and checked on open (:func:`verify_attrs`).
"""
from __future__ import annotations

import json
import re
import zlib
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from vitac.runtime.errors import EpisodeCorruptError

__all__ = ["IMAGE_CRC_GROUP", "EVENTS_CRC", "ATTRS_ATTR", "CHECKED", "crc32", "attrs_checksums", "seal_attrs",
           "reseal_attrs", "verify_attrs", "read_dataset", "check_crc", "h5_reason"]

#: Group of the per-frame image CRC32 datasets (one per camera).
IMAGE_CRC_GROUP = "checksums/images"
#: The per-event CRC32 dataset.
EVENTS_CRC = "checksums/events"
#: Root attribute holding the CRC32 of every attribute (JSON).
ATTRS_ATTR = "checksums_attrs"
#: Keyword arguments for every numeric dataset a writer creates.
CHECKED: dict[str, Any] = {"fletcher32": True}

_ERRMSG = re.compile(r"error message = '([^']*)'")


def crc32(data: Any) -> int:
    """CRC32 of a bytes-like object or a uint8 array."""
    return zlib.crc32(memoryview(np.ascontiguousarray(data)).cast("B")) & 0xFFFFFFFF


def _canonical(value: Any) -> bytes:
    """The bytes an attribute value is checksummed by (the same after a reopen)."""
    if isinstance(value, str):
        return b"s" + value.encode("utf-8", "surrogatepass")
    if isinstance(value, bytes):
        return b"s" + value
    a = np.asarray(value)
    if a.dtype.kind == "O":
        return b"o" + json.dumps([x.decode() if isinstance(x, bytes) else str(x) for x in a.ravel()]).encode()
    return b"a" + a.dtype.str.encode() + repr(a.shape).encode() + a.tobytes()


def _objects(f: h5py.File) -> dict[str, h5py.HLObject]:
    out: dict[str, h5py.HLObject] = {"/": f}
    f.visititems(lambda name, obj: out.setdefault("/" + name, obj) and None)
    return out


def attrs_checksums(f: h5py.File) -> dict[str, dict[str, str]]:
    """``{object path: {attribute: crc32 hex}}`` of every attribute in ``f`` but :data:`ATTRS_ATTR`."""
    out: dict[str, dict[str, str]] = {}
    for name, obj in _objects(f).items():
        sums = {k: _crc(v) for k, v in obj.attrs.items() if not (name == "/" and k == ATTRS_ATTR)}
        if sums:
            out[name] = sums
    return out


def seal_attrs(f: h5py.File) -> dict[str, dict[str, str]]:
    """Store the checksums of every attribute of ``f`` (call after changing attributes); returns them."""
    sums = attrs_checksums(f)
    f.attrs[ATTRS_ATTR] = json.dumps(sums, sort_keys=True, separators=(",", ":"))
    return sums


def reseal_attrs(f: h5py.File, sums: dict[str, dict[str, str]], changed: dict[str, list[str]]) -> None:
    """Update ``sums`` (from :func:`seal_attrs`) for the attributes ``changed`` ({object path: keys}) and store it.

    What a writer that knows which attributes it set calls on each flush: reading ~60
    attributes back costs ~6 ms, these few ~0.3 ms.
    """
    for obj, keys in changed.items():
        attrs = f.attrs if obj == "/" else f[obj].attrs
        for key in keys:
            sums.setdefault(obj, {})[key] = _crc(attrs[key])
    f.attrs[ATTRS_ATTR] = json.dumps(sums, sort_keys=True, separators=(",", ":"))


def _crc(value: Any) -> str:
    return f"{zlib.crc32(_canonical(value)) & 0xFFFFFFFF:08x}"


def verify_attrs(f: h5py.File, path: Path, root: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """Check every sealed attribute of ``f``; returns what it read, ``{object path: {attribute: value}}``.

    Args:
        f: the open file.
        path: its name, for errors.
        root: the root attributes, when the caller has read them already (each HDF5
            attribute read costs ~0.1 ms: a listing reads each once).

    Raises:
        EpisodeCorruptError: naming the first attribute that is missing or fails its CRC32.
    """
    root = dict(f.attrs.items()) if root is None else root
    read: dict[str, dict[str, Any]] = {"/": root}
    raw = root.get(ATTRS_ATTR)
    if raw is None:
        return read  # written before attribute checksums
    try:
        stored = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
        if not isinstance(stored, dict):
            raise ValueError("not an object")
    except ValueError as exc:
        raise EpisodeCorruptError(path, f"root attribute {ATTRS_ATTR!r} is not the JSON of attribute "
                                  f"checksums ({exc}): the file is corrupt") from None
    for obj, sums in stored.items():
        if not isinstance(sums, dict):
            raise EpisodeCorruptError(path, f"root attribute {ATTRS_ATTR!r} is malformed at {obj!r}: "
                                      f"the file is corrupt")
        if obj not in read:
            if obj not in f:
                raise EpisodeCorruptError(path, f"object {obj} is missing (its attributes were checksummed)")
            read[obj] = dict(f[obj].attrs.items())
        values = read[obj]
        for key, crc in sums.items():
            if key not in values:
                raise EpisodeCorruptError(path, f"attribute {key!r} of {obj} is missing (it was checksummed)")
            got = _crc(values[key])
            if got != crc:
                raise EpisodeCorruptError(path, f"attribute {key!r} of {obj} fails its CRC32 "
                                          f"(stored {crc}, computed {got}): the file is corrupt")
    return read


def h5_reason(exc: BaseException) -> str:
    """The useful part of an HDF5 error message (its OS error when there is one)."""
    text = str(exc)
    m = _ERRMSG.search(text)
    return m.group(1) if m else text.split("\n")[0][:200]


def read_dataset(f: h5py.File, name: str, path: Path, n: int | None = None) -> np.ndarray:
    """``f[name][:n]`` (all when ``n`` is None); EpisodeCorruptError naming the dataset when it fails.

    A Fletcher-32 mismatch, a chunk beyond the end of a truncated file and a broken chunk
    index all surface here.
    """
    try:
        ds = f[name]
        return ds[()] if ds.shape == () else (ds[:] if n is None else ds[:n])
    except (OSError, KeyError, RuntimeError, ValueError) as exc:
        raise EpisodeCorruptError(path, f"dataset /{name}: data fails its checksum or cannot be read "
                                  f"(corrupt or truncated): {h5_reason(exc)}") from None


def check_crc(data: np.ndarray, stored: int, where: str, path: Path) -> None:
    """EpisodeCorruptError unless ``crc32(data) == stored``; ``where`` names the dataset and frame."""
    got = crc32(data)
    if got != int(stored):
        raise EpisodeCorruptError(path, f"{where}: bytes fail their CRC32 (stored {int(stored):08x}, "
                                  f"computed {got:08x}): the file is corrupt")
