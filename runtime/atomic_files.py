"""Files written atomically and durably: a reader sees the old file or the whole new one, never a part.

House rule 4 ("nothing is lost"): a crash, a full disk or a power cut while a result, a
calibration or a checkpointed evaluation is being written must leave the previous file as it
was. :func:`write_bytes_atomic` does what that takes on POSIX:

1. write to a temporary file *in the same directory* (a rename across file systems is a copy),
   named per process and thread so concurrent writers never share one;
2. flush and ``fsync`` it, so the data are on disk before the name points at them (ext4 and
   XFS may otherwise commit the rename first and leave a zero-length file after a power cut);
3. ``os.replace`` it onto the target (atomic on POSIX);
4. ``fsync`` the directory, so the rename itself survives a power cut (best effort: some file
   systems refuse to open a directory for that, which costs only this last guarantee).

On any failure the temporary file is removed and the target is untouched.
"""
from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_output", "write_bytes_atomic", "write_text_atomic"]


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.partial")


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(path: str | Path, *, durable: bool = True, mode: int | None = None) -> Iterator[BinaryIO]:
    """A binary file to write ``path``'s new content into; it replaces ``path`` when the block ends.

    If the block raises, ``path`` is untouched and the temporary file is removed. ``durable``:
    fsync the file and its directory (module docstring); False for caches that cost only time
    to rebuild. ``mode``: permission bits for the new file (default: the process's umask, as
    for any new file); pass the old file's to keep them when replacing it.

    Example::

        with atomic_output("calibration.npz") as f:
            np.savez_compressed(f, reference=reference)
    """
    path = Path(path)
    tmp = _temporary_name(path)
    try:
        with open(tmp, "wb") as f:
            yield f
            f.flush()
            if durable:
                os.fsync(f.fileno())
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):  # e.g. EROFS: never hide the error that got us here
            tmp.unlink(missing_ok=True)
        raise
    if durable:
        _fsync_directory(path.parent)


def write_bytes_atomic(path: str | Path, data: bytes | Callable[[BinaryIO], object], *,
                       durable: bool = True, make_parents: bool = False, mode: int | None = None) -> Path:
    """Replace ``path`` with ``data`` atomically (module docstring); returns ``path``.

    Args:
        path: the target file.
        data: the bytes, or a function that writes them into the open binary file it is given
            (e.g. ``lambda f: fig.savefig(f, format="png")``).
        durable: fsync the file and its directory (False: a cache).
        make_parents: create missing parent directories first.
        mode: permission bits of the new file (:func:`atomic_output`).
    """
    path = Path(path)
    if make_parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path, durable=durable, mode=mode) as f:
        if callable(data):
            data(f)
        else:
            f.write(data)
    return path


def write_text_atomic(path: str | Path, text: str, *, durable: bool = True, make_parents: bool = False) -> Path:
    """Replace ``path`` with ``text`` (UTF-8) atomically; returns ``path``."""
    return write_bytes_atomic(path, text.encode("utf-8"), durable=durable, make_parents=make_parents)
