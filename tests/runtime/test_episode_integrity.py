"""Corrupt episode files: checksums detect them, every tool names them in one line and goes on.

Truncated files, a flipped byte in a numeric dataset, an image or an attribute, a ``.partial``
left by a full disk (a file-size limit in a child process), old files without checksums.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from vitac.cli import main
from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter, partial_path, recover
from vitac.runtime.episode.index import INDEX_NAME, list_index
from vitac.runtime.episode.maintenance import EpisodeQuarantinedError, verify_episode
from vitac.runtime.errors import EpisodeCorruptError, EpisodeError

EE = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, 0.0, 0.2, 1, 0, 0, 0.0])
STATE = np.r_[EE, 0.0, 0.0]


def _top(i: int) -> np.ndarray:
    """A raw top image whose bytes are unique in the file (so a test can find and flip them)."""
    rng = np.random.default_rng(1000 + i)
    return rng.integers(0, 256, (16, 16, 3), dtype=np.uint8)


def _write(path, n=8, obj="zzcable", close=True):
    w = EpisodeWriter(path, EpisodeMeta(sim=True, object=obj, object_kind="1d"), top="raw", tactile="png",
                      flush_every=4)
    for i in range(n):
        w.append(top=_top(i), tactile=np.full((16, 16, 3), 9 + i, np.uint8), ee_pose=EE,
                 joint_positions=np.zeros(14), gripper=np.zeros(2), qpos=STATE,
                 action=STATE + np.r_[0.001 * i, np.zeros(15)],
                 sim={"i": i})
    w.add_event(0.1, "note", "hello")
    w.set_outcome({"outcome": "success", "labelled": True})  # as the simulator's recorder measures it
    return w.close() if close else w


def _flip(path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x5A
    path.write_bytes(bytes(data))


def _chunk_offset(path, dataset: str) -> int:
    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info(0)
    return int(info.byte_offset) + int(info.size) // 2


def _one_line_error(capsys, *argv) -> str:
    assert main(list(argv)) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_flipped_byte_in_a_numeric_dataset_is_detected(tmp_path, capsys):
    """Fletcher-32: a byte flipped inside /action's chunk fails open, naming the file and the dataset."""
    path = _write(tmp_path / "ep.hdf5")
    _flip(path, _chunk_offset(path, "action"))
    with pytest.raises(EpisodeCorruptError, match=r"dataset /action: data fails its checksum") as info:
        Episode.open(path)
    assert info.value.path == path
    err = _one_line_error(capsys, "episode", "info", str(path))
    assert str(path) in err and "/action" in err
    _one_line_error(capsys, "episode", "show", str(path), "--out", str(tmp_path / "sheet.png"))


def test_flipped_byte_in_an_image_is_detected(tmp_path, capsys):
    """CRC32 per image: a flipped byte of frame 5's raw top image fails when its bytes are read."""
    path = _write(tmp_path / "ep.hdf5")
    data = path.read_bytes()
    offset = data.find(_top(5).tobytes())
    assert offset > 0 and data.count(_top(5).tobytes()) == 1
    _flip(path, offset + 100)
    with Episode.open(path) as ep:
        ep.image("top", 4)
        with pytest.raises(EpisodeCorruptError, match=r"/observations/images/top\[5\]: bytes fail their CRC32"):
            ep.image("top", 5)
    with pytest.raises(EpisodeCorruptError, match=r"top\[5\]"):
        verify_episode(path)
    assert "top[5]" in _one_line_error(capsys, "episode", "info", str(path))  # info reads every image's bytes


def test_flipped_byte_in_a_string_attribute_is_detected(tmp_path):
    """Attribute checksums: the object name (a string in HDF5's global heap) flipped fails open, naming it."""
    path = _write(tmp_path / "ep.hdf5")
    data = path.read_bytes()
    assert data.count(b"zzcable") == 1
    _flip(path, data.find(b"zzcable") + 2)
    with pytest.raises(EpisodeCorruptError, match=r"attribute 'object' of / fails its CRC32"):
        Episode.open(path)


def test_truncated_file_is_one_line(tmp_path, capsys):
    """A file cut short: open fails as corrupt; info prints one line and exits 1."""
    path = _write(tmp_path / "ep.hdf5")
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.truncate(size // 2)
    with pytest.raises(EpisodeCorruptError, match="truncated|corrupt"):
        Episode.open(path)
    assert str(path) in _one_line_error(capsys, "episode", "info", str(path))


def _strip_checksums(src, dst) -> None:
    """A copy of ``src`` as a writer without checksums made it: no filters, no /checksums, no seal."""
    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        for k, v in a.attrs.items():
            if k != "checksums_attrs":
                b.attrs[k] = v

        def copy(name, obj):
            if name.startswith("checksums"):
                return
            if isinstance(obj, h5py.Group):
                b.require_group(name).attrs.update(obj.attrs)
            else:
                kw = {"maxshape": (None,) + obj.shape[1:], "chunks": obj.chunks} if obj.chunks else {}
                ds = b.create_dataset(name, data=obj[()], dtype=obj.dtype, **kw)
                ds.attrs.update(obj.attrs)

        a.visititems(copy)


def test_old_files_without_checksums_still_read(tmp_path):
    """A file written before checksums reads, verifies (by decoding) and lists as before."""
    new = _write(tmp_path / "new.hdf5")
    old = tmp_path / "old.hdf5"
    _strip_checksums(new, old)
    with h5py.File(old, "r") as f:
        assert "checksums" not in f and "checksums_attrs" not in f.attrs and f["action"].fletcher32 is False
    with Episode.open(old) as ep, Episode.open(new) as ref:
        assert len(ep) == 8 and not ep.has_image_checksums("top")
        np.testing.assert_array_equal(ep.image("top", 5), ref.image("top", 5))
        np.testing.assert_array_equal(ep.action, ref.action)
        assert ep.events == ref.events and ep.meta == ref.meta
    assert verify_episode(old) == 8
    assert [e.error for e in list_index(tmp_path)] == [None, None]


def _bad_directory(tmp_path):
    """Two good episodes, one with a flipped chunk, one truncated, one empty."""
    d = tmp_path / "eps"
    d.mkdir()
    _write(d / "a_good.hdf5")
    flipped = _write(d / "b_flipped.hdf5")
    _flip(flipped, _chunk_offset(flipped, "observations/qpos"))
    cut = _write(d / "c_cut.hdf5")
    with open(cut, "r+b") as f:
        f.truncate(cut.stat().st_size // 3)
    (d / "d_empty.hdf5").write_bytes(b"")
    _write(d / "e_good.hdf5")
    return d


def test_episode_list_names_bad_files_in_one_line_and_skips_them(tmp_path, capsys):
    """`vitac episode list DIR`: the good episodes on stdout, each bad file in one line on stderr."""
    d = _bad_directory(tmp_path)
    assert main(["episode", "list", str(d)]) == 0
    cap = capsys.readouterr()
    assert "a_good" in cap.out and "e_good" in cap.out and "2 episode(s)" in cap.out and "3 unreadable" in cap.out
    lines = cap.err.strip().splitlines()
    assert len(lines) == 3 and "Traceback" not in cap.err
    assert "b_flipped.hdf5" in lines[0] and "/observations/qpos" in lines[0] and "checksum" in lines[0]
    assert "c_cut.hdf5" in lines[1] and "d_empty.hdf5" in lines[2]
    assert main(["episode", "list", str(d), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [e["id"] for e in doc["episodes"]] == ["a_good", "e_good"] and len(doc["unreadable"]) == 3


def test_report_and_label_go_on_past_bad_files(tmp_path, capsys):
    """`vitac report` lists the bad files as unreadable; `vitac label` names each and labels the rest."""
    d = _bad_directory(tmp_path)
    assert main(["report", str(d), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["overall"]["n"] == 2
    assert sorted(os.path.basename(u["path"]) for u in doc["unreadable"]) == [
        "b_flipped.hdf5", "c_cut.hdf5", "d_empty.hdf5"]
    assert main(["label", str(d), "--json"]) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["files"] == 5
    failed = {os.path.basename(e["path"]): e["error"] for e in summary["failed"]}
    assert set(failed) >= {"b_flipped.hdf5", "c_cut.hdf5", "d_empty.hdf5"}
    assert "/observations/qpos" in failed["b_flipped.hdf5"]
    assert all("\n" not in e for e in failed.values())


def test_recover_quarantines_a_truncated_partial(tmp_path, capsys):
    """A .partial that cannot be made whole is moved to quarantine/ (nothing deleted), exit 1, said so."""
    w = _write(tmp_path / "ep.hdf5", close=False)
    w.abandon()
    part = partial_path(tmp_path / "ep.hdf5")
    with open(part, "r+b") as f:
        f.truncate(part.stat().st_size // 2)
    size = part.stat().st_size
    err = _one_line_error(capsys, "episode", "recover", str(part))
    assert "cannot be made whole" in err and "quarantine" in err
    moved = tmp_path / "quarantine" / part.name
    assert not part.exists() and moved.stat().st_size == size
    assert not (tmp_path / "ep.hdf5").exists()


def test_recover_quarantines_a_partial_with_a_flipped_chunk_and_an_empty_one(tmp_path):
    """A .partial whose data fails a checksum, and a 0-byte one, are not 'recovered' but quarantined."""
    w = _write(tmp_path / "ep.hdf5", close=False)
    w.abandon()
    part = partial_path(tmp_path / "ep.hdf5")
    _flip(part, _chunk_offset(part, "observations/ee_pose"))
    with pytest.raises(EpisodeQuarantinedError, match=r"/observations/ee_pose") as info:
        recover(part)
    assert info.value.quarantined == tmp_path / "quarantine" / part.name and info.value.quarantined.exists()
    empty = tmp_path / "other.hdf5.partial"
    empty.write_bytes(b"")
    with pytest.raises(EpisodeQuarantinedError, match="empty"):
        recover(empty)
    assert (tmp_path / "quarantine" / empty.name).exists() and not (tmp_path / "ep.hdf5").exists()


def test_recover_keeps_the_frames_before_a_bad_image(tmp_path, capsys):
    """A .partial whose frame 5 image fails its CRC32 (a write cut short) recovers frames 0-4, says so."""
    w = _write(tmp_path / "ep.hdf5", close=False)
    w.abandon()
    part = partial_path(tmp_path / "ep.hdf5")
    data = part.read_bytes()
    _flip(part, data.find(_top(5).tobytes()) + 7)
    assert main(["episode", "recover", str(part)]) == 0
    out = capsys.readouterr().out
    assert "5 frames" in out and "3 unreadable frame(s) after them dropped" in out and "top[5]" in out
    assert verify_episode(tmp_path / "ep.hdf5") == 5


FULL_DISK_WRITER = textwrap.dedent("""
    import json, resource, signal, sys
    import numpy as np
    from vitac.runtime.episode import EpisodeMeta, EpisodeWriter
    from vitac.runtime.errors import EpisodeStorageError
    path, limit = sys.argv[1], int(sys.argv[2])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG, like ENOSPC
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    ee = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, 0.0, 0.2, 1, 0, 0, 0.0])
    rng = np.random.default_rng(0)
    n = 0
    try:
        w = EpisodeWriter(path, EpisodeMeta(sim=True, object="cable", object_kind="1d"), top="raw", tactile="raw",
                          flush_every=3)
        for n in range(100000):
            img = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
            w.append(top=img, tactile=img, ee_pose=ee, joint_positions=np.zeros(14), gripper=np.zeros(2),
                     qpos=np.r_[ee, 0, 0], action=np.r_[ee, 0, 0])
        print(json.dumps({"error": None}))
    except EpisodeStorageError as exc:
        print(json.dumps({"error": str(exc), "appended": n}))
""")


def _full_disk(path, limit: int) -> dict:
    proc = subprocess.run([sys.executable, "-c", FULL_DISK_WRITER, str(path), str(limit)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_full_disk_at_the_start_leaves_no_partial(tmp_path):
    """No space for even the header: the writer refuses with a clear error and leaves no 0-byte .partial."""
    out = _full_disk(tmp_path / "ep.hdf5", 0)
    assert out["error"] and "file size limit" in out["error"] and "no file is left" in out["error"]
    assert list(tmp_path.iterdir()) == []


def test_partial_from_a_full_disk_is_recovered_whole_or_quarantined(tmp_path, capsys):
    """The disk fills mid-recording: the writer says so; recover then either gives a file whose every
    checksum verifies with the frames flushed before, or quarantines it, never a broken 'recovered' file."""
    path = tmp_path / "ep.hdf5"
    out = _full_disk(path, 200_000)
    assert out["error"] and "write failed" in out["error"] and out["appended"] > 3
    part = partial_path(path)
    assert part.exists()
    code = main(["episode", "recover", str(part)])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    if code == 0:
        assert verify_episode(path) >= 1
        assert main(["episode", "info", str(path)]) == 0
    else:
        assert "quarantine" in cap.err and (tmp_path / "quarantine" / part.name).exists()
    # the same file cut shorter still is never "recovered" broken either
    again = tmp_path / "again.hdf5"
    _full_disk(again, 200_000)
    with open(partial_path(again), "r+b") as f:
        f.truncate(150_000)
    with pytest.raises(EpisodeQuarantinedError):
        recover(partial_path(again))


READ_ONLY_WRITER = textwrap.dedent("""
    import json, os, sys
    from vitac.runtime.episode import EpisodeMeta, EpisodeWriter
    from vitac.runtime.errors import EpisodeStorageError
    if os.geteuid() == 0:
        os.setuid(65534)  # root writes anywhere: be nobody to meet a read-only directory
    try:
        EpisodeWriter(sys.argv[1], EpisodeMeta(sim=True, object="cable", object_kind="1d"))
        print(json.dumps({"error": None}))
    except EpisodeStorageError as exc:
        print(json.dumps({"error": str(exc)}))
""")


def test_read_only_directory_is_a_clear_storage_error(tmp_path):
    """A directory the recorder may not write: EpisodeStorageError saying so, nothing left behind."""
    import tempfile

    base = tempfile.mkdtemp(prefix="vitac-ro-")
    try:
        os.chmod(base, 0o755)
        ro = os.path.join(base, "episodes")
        os.mkdir(ro, 0o555)
        os.chmod(ro, 0o555)
        proc = subprocess.run([sys.executable, "-c", READ_ONLY_WRITER, os.path.join(ro, "ep.hdf5")],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        err = json.loads(proc.stdout.strip().splitlines()[-1])["error"]
        assert err and "read-only or not writable" in err and "ep.hdf5.partial" in err
        assert os.listdir(ro) == []
    finally:
        os.chmod(os.path.join(base, "episodes"), 0o755)
        shutil.rmtree(base)


KILLED_EARLY = textwrap.dedent("""
    import sys, time
    import numpy as np
    from vitac.runtime.episode import EpisodeMeta, EpisodeWriter
    w = EpisodeWriter(sys.argv[1], EpisodeMeta(sim=True, object="cable", object_kind="1d"), flush_every=30)
    ee = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, 0.0, 0.2, 1, 0, 0, 0.0])
    img = np.full((32, 32, 3), 7, np.uint8)
    for i in range(1000):
        w.append(top=img, tactile=img, ee_pose=ee, joint_positions=np.zeros(14), gripper=np.zeros(2),
                 qpos=np.r_[ee, 0, 0], action=np.r_[ee, 0, 0], sim={"i": i})
        print(i + 1, flush=True)
        time.sleep(1 / 30)  # at most 30 fps, the controller's rate (never a catch-up burst)
""")


def test_sigkill_in_the_first_second_keeps_the_first_frames(tmp_path):
    """Killed after 24 frames at 30 fps (~0.8 s, flush_every=30): the frames older than the flush
    interval (0.5 s) are on disk; before, nothing was written before the 30th frame."""
    path = tmp_path / "ep.hdf5"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_EARLY, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        appended = 0
        while appended < 24 and time.monotonic() < deadline:  # 24 frames = 0.8 s
            appended = int(proc.stdout.readline() or 0) or appended
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert appended >= 24
    with Episode.open(recover(partial_path(path))) as ep:
        assert len(ep) >= 24 - 16  # at most 0.5 s (15 frames) + the one in flight were still buffered
        np.testing.assert_array_equal(ep.sim["i"], np.arange(len(ep)))


def test_index_is_used_and_kept_up_to_date(tmp_path, monkeypatch):
    """A listing opens only files new or changed since the index was written; labels refresh entries."""
    from vitac.runtime.episode import index as index_mod
    from vitac.runtime.evaluation.outcome_label import write_outcome_label

    _write(tmp_path / "ep0.hdf5")
    assert not (tmp_path / INDEX_NAME).exists()  # a directory nobody lists gets no index
    assert len(list_index(tmp_path)) == 1 and (tmp_path / INDEX_NAME).exists()
    for k in (1, 2):
        _write(tmp_path / f"ep{k}.hdf5")  # the writer's close indexes it: the directory has an index
    opened = []
    real = index_mod.summarise_file
    monkeypatch.setattr(index_mod, "summarise_file", lambda p, s=None: opened.append(p.name) or real(p, s))
    assert [e.frames for e in list_index(tmp_path)] == [8, 8, 8] and opened == []
    write_outcome_label(tmp_path / "ep1.hdf5", {"outcome": "success"})
    opened.clear()
    entries = list_index(tmp_path)
    assert entries[1].label["outcome"] == "success" and opened == []  # update_episode refreshed it
    shutil.copyfile(tmp_path / "ep0.hdf5", tmp_path / "ep3.hdf5")
    (tmp_path / "ep2.hdf5").unlink()
    assert [e.id for e in list_index(tmp_path)] == ["ep0", "ep1", "ep3"] and opened == ["ep3.hdf5"]
    (tmp_path / INDEX_NAME).write_text("{not json")
    assert len(list_index(tmp_path)) == 3  # a broken index is rebuilt


def test_recover_refuses_a_live_recording_without_quarantining_it(tmp_path):
    """recover on a .partial another process is writing: a plain error, the file stays where it is."""
    code = textwrap.dedent("""
        import sys, time
        import numpy as np
        from vitac.runtime.episode import EpisodeMeta, EpisodeWriter
        w = EpisodeWriter(sys.argv[1], EpisodeMeta(sim=True, object="cable", object_kind="1d"))
        print("ready", flush=True)
        time.sleep(60)
    """)
    path = tmp_path / "ep.hdf5"
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with pytest.raises(EpisodeError, match="another process") as info:
            recover(partial_path(path))
        assert not isinstance(info.value, EpisodeQuarantinedError) and partial_path(path).exists()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
