"""runtime/atomic_files.py: a failed write leaves the old file and no temporary; the data are fsynced."""
from __future__ import annotations

import json
import os
import threading

import pytest

from vitac.runtime import atomic_files
from vitac.runtime.atomic_files import atomic_output, write_bytes_atomic, write_text_atomic


def test_replaces_the_file_and_leaves_nothing_else(tmp_path):
    path = tmp_path / "result.json"
    path.write_text("old")
    assert write_text_atomic(path, json.dumps({"a": 1})) == path
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_a_writer_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "plot.png"
    path.write_bytes(b"old")

    def half_then_fail(f):
        f.write(b"half a fi")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_bytes_atomic(path, half_then_fail)
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


def test_a_missing_directory_is_an_error_unless_asked_to_make_it(tmp_path):
    target = tmp_path / "a" / "b" / "c.txt"
    with pytest.raises(FileNotFoundError):
        write_text_atomic(target, "x")
    write_text_atomic(target, "x", make_parents=True)
    assert target.read_text() == "x"


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="names open files through Linux's /proc")
def test_durable_writes_fsync_the_file_and_the_directory(tmp_path, monkeypatch):
    synced: list[str] = []
    real_fsync = os.fsync

    def spy(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}") if os.path.exists(f"/proc/self/fd/{fd}") else str(fd))
        real_fsync(fd)

    monkeypatch.setattr(atomic_files.os, "fsync", spy)
    path = tmp_path / "checkpoint.json"
    write_text_atomic(path, "{}")
    assert len(synced) == 2
    assert synced[0].endswith(".partial") and synced[1] == str(tmp_path)  # the data, then the rename
    synced.clear()
    write_text_atomic(path, "{}", durable=False)
    assert synced == []


def test_concurrent_writers_never_share_a_temporary_file(tmp_path):
    path = tmp_path / "index.json"
    errors: list[BaseException] = []

    def writer(k: int) -> None:
        try:
            for i in range(20):
                with atomic_output(path, durable=False) as f:
                    f.write(json.dumps({"writer": k, "i": i, "pad": "x" * 4096}).encode())
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert json.loads(path.read_text())["i"] == 19  # whole, from one writer's last write
    assert sorted(p.name for p in tmp_path.iterdir()) == ["index.json"]


def test_a_mode_is_set_on_the_new_file_before_it_replaces_the_old(tmp_path):
    path = tmp_path / "model.onnx"
    write_bytes_atomic(path, b"x", mode=0o640)
    assert path.stat().st_mode & 0o777 == 0o640
