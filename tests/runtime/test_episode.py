"""The HDF5 episode file: round trip, crash safety, clear errors, ACT compatibility."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from vitac.runtime.episode import (
    SCHEMA, Episode, EpisodeMeta, EpisodeWriter, ImageCodec, Labels, list_episodes, partial_path, recover,
    write_labels,
)
from vitac.runtime.errors import ConfigError, EpisodeError, InputError

TOP_HW, TAC_HW = (48, 64), (40, 40)


def _quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _frame(rng: np.random.Generator, i: int) -> dict:
    ee = np.concatenate([rng.normal(size=3), _quat(rng), rng.normal(size=3), _quat(rng)])
    g = rng.uniform(0, 0.02, 2)
    return dict(
        top=rng.integers(0, 256, TOP_HW + (3,), dtype=np.uint8),
        tactile=rng.integers(0, 256, TAC_HW + (3,), dtype=np.uint8),
        ee_pose=ee, joint_positions=rng.normal(size=14), gripper=g, qpos=np.concatenate([ee, g]),
        action=np.concatenate([ee, g]) + 0.0, action_cartesian=np.concatenate([ee, g]),
        action_joint=rng.normal(size=16), timestamp=0.033 * i + 0.001,
        sim={"arc_length": float(i) * 0.01, "offset": rng.normal(size=2)},
        predictions={"completion": rng.uniform(0, 1, 5), "chunk_index": float(i // 5)},
    )


def _meta(**kw) -> EpisodeMeta:
    return EpisodeMeta(sim=True, object="shoelace", object_kind="1d", extra={"seed": 3, "tactile_pad": {}}, **kw)


def _write(path, n=7, seed=0, codecs=None, flush_every=3, encode_workers=0):
    rng = np.random.default_rng(seed)
    frames = [_frame(rng, i) for i in range(n)]
    codecs = codecs or {"top": "raw", "tactile": "png"}
    with EpisodeWriter(path, _meta(), flush_every=flush_every, encode_workers=encode_workers, **codecs) as w:
        for fr in frames:
            w.append(**fr)
        w.add_event(0.1, "note", "hello", value=np.float64(2.5))
        w.set_outcome({"outcome": "success", "completion_ratio": 0.97})
    return frames


def _canon(ee: np.ndarray) -> np.ndarray:
    ee = ee.copy()
    for off in (3, 10):
        if ee[off] < 0:
            ee[off:off + 4] *= -1
    return ee


@pytest.mark.parametrize("encode_workers", [0, 2])
def test_round_trip_every_field(tmp_path, encode_workers):
    """Every appended field, event, outcome and meta reads back equal (lossless codecs exactly), any encoder threads."""
    path = tmp_path / "ep.hdf5"
    frames = _write(path, encode_workers=encode_workers)
    with Episode.open(path) as ep:
        assert len(ep) == 7 and ep.complete and ep.schema == SCHEMA
        assert ep.meta == _meta()
        for i, fr in enumerate(frames):
            np.testing.assert_array_equal(ep.image("top", i), fr["top"])
            np.testing.assert_array_equal(ep.image("tactile", i), fr["tactile"])
            np.testing.assert_allclose(ep.ee_pose[i], _canon(fr["ee_pose"]))
            np.testing.assert_allclose(ep.joint_positions[i], fr["joint_positions"])
            np.testing.assert_allclose(ep.gripper[i], fr["gripper"])
            np.testing.assert_allclose(ep.qpos[i][:14], _canon(fr["qpos"][:14]))
            np.testing.assert_allclose(ep.action_joint[i], fr["action_joint"])
            np.testing.assert_allclose(ep.timestamps[i], fr["timestamp"])
            np.testing.assert_allclose(ep.sim["offset"][i], fr["sim"]["offset"])
            np.testing.assert_allclose(ep.predictions["completion"][i], fr["predictions"]["completion"])
        assert ep.images("tactile").shape == (7,) + TAC_HW + (3,)
        assert ep.image_size("top") == TOP_HW and ep.image_codec("tactile") == "png"
        assert ep.events == [{"time_s": 0.1, "kind": "note", "message": "hello", "value": 2.5}]
        assert ep.outcome == {"outcome": "success", "completion_ratio": 0.97}
        assert ep.labels is None
        assert ep.duration_s == pytest.approx(frames[-1]["timestamp"] + 1 / 30)


def test_quaternions_stored_on_upper_hemisphere(tmp_path):
    """Quaternions are flipped onto qw >= 0 (same rotation) in ee_pose and cartesian qpos/action."""
    path = tmp_path / "ep.hdf5"
    _write(path, n=12, seed=5)
    with Episode.open(path) as ep:
        for arr in (ep.ee_pose, ep.qpos, ep.action, ep.action_cartesian):
            assert np.all(arr[:, 3] >= 0) and np.all(arr[:, 10] >= 0)


def test_jpeg_codec_is_lossy_but_close(tmp_path):
    """A JPEG camera decodes to the stored size with a small mean error on smooth images."""
    path = tmp_path / "ep.hdf5"
    smooth = np.tile(np.linspace(0, 255, TOP_HW[1], dtype=np.uint8)[None, :, None], (TOP_HW[0], 1, 3))
    rng = np.random.default_rng(1)
    fr = _frame(rng, 0) | {"top": smooth}
    with EpisodeWriter(path, _meta(), top=ImageCodec(codec="jpeg", jpeg_quality=90)) as w:
        w.append(**fr)
    with Episode.open(path) as ep:
        img = ep.image("top", 0)
        assert img.shape == TOP_HW + (3,) and ep.image_codec("top") == "jpeg"
        assert np.abs(img.astype(int) - smooth).mean() < 3.0


def test_rgb_semantics_preserved_for_each_codec(tmp_path):
    """A pure red frame reads back red (R channel first) whatever the codec."""
    red = np.zeros(TAC_HW + (3,), np.uint8)
    red[..., 0] = 255
    for codec in ("png", "jpeg", "raw"):
        path = tmp_path / f"{codec}.hdf5"
        fr = _frame(np.random.default_rng(0), 0) | {"tactile": red}
        with EpisodeWriter(path, _meta(), tactile=codec) as w:
            w.append(**fr)
        with Episode.open(path) as ep:
            px = ep.image("tactile", 0)[20, 20].astype(int)
            assert px[0] > 240 and px[1] < 15 and px[2] < 15, codec


def test_act_layout_readable_with_plain_h5py(tmp_path):
    """ACT tooling reads /observations/qpos and /action as (T, 16) float arrays with plain h5py."""
    path = tmp_path / "ep.hdf5"
    frames = _write(path, n=5)
    with h5py.File(path, "r") as f:
        qpos, action = f["/observations/qpos"][()], f["/action"][()]
        assert qpos.shape == (5, 16) and action.shape == (5, 16)
        assert qpos.dtype.kind == "f" and action.dtype.kind == "f"
        np.testing.assert_allclose(f["/observations/joint_positions"][()][2], frames[2]["joint_positions"])
        assert f["/action_raw/joint"].shape == (5, 16)
        assert f.attrs["schema"] == SCHEMA and f.attrs["complete"]
        assert f["/observations/images/top"].attrs["color_order"] == "RGB"


def test_unclosed_writer_leaves_no_final_file(tmp_path):
    """A writer never closed leaves only <name>.partial; the reader refuses it unless allowed."""
    path = tmp_path / "ep.hdf5"
    rng = np.random.default_rng(0)
    w = EpisodeWriter(path, _meta(), flush_every=2)
    for i in range(5):
        w.append(**_frame(rng, i))
    w.flush()
    assert not path.exists() and partial_path(path).exists()
    with pytest.raises(EpisodeError, match="closing mark") as exc:
        Episode.open(partial_path(path))
    assert exc.value.path == partial_path(path)
    with Episode.open(partial_path(path), allow_partial=True) as ep:
        assert len(ep) == 5 and not ep.complete
    w.discard()
    assert not partial_path(path).exists()


def test_exception_in_with_block_keeps_partial_and_recover_finalises(tmp_path):
    """An exception inside `with` keeps the flushed .partial; recover() turns it into a complete file."""
    path = tmp_path / "ep.hdf5"
    rng = np.random.default_rng(0)
    with pytest.raises(RuntimeError):
        with EpisodeWriter(path, _meta(), flush_every=100) as w:
            for i in range(4):
                w.append(**_frame(rng, i))
            raise RuntimeError("robot fault")
    assert not path.exists()
    final = recover(partial_path(path))
    assert final == path and not partial_path(path).exists()
    with Episode.open(path) as ep:
        assert len(ep) == 4 and ep.root_attrs["recovered"]
        assert ep.events[-1]["kind"] == "recovered"


def test_recover_cuts_to_common_length(tmp_path):
    """recover() cuts datasets of unequal length (a crash mid-write) to the shortest."""
    path = tmp_path / "ep.hdf5"
    rng = np.random.default_rng(0)
    w = EpisodeWriter(path, _meta(), flush_every=1)
    for i in range(6):
        w.append(**_frame(rng, i))
    w.abandon()
    with h5py.File(partial_path(path), "r+") as f:  # simulate a crash between two datasets' writes
        f["action"].resize((4, 16))
    with Episode.open(partial_path(path), allow_partial=True) as ep:
        assert len(ep) == 4
    with Episode.open(recover(partial_path(path))) as ep:
        assert len(ep) == 4 and ep.images("top").shape[0] == 4


def test_missing_foreign_truncated_files_raise_episode_error(tmp_path):
    """Missing, non-HDF5, foreign HDF5, unknown schema, and cut-off files raise EpisodeError naming the path."""
    missing = tmp_path / "nope.hdf5"
    with pytest.raises(EpisodeError, match="does not exist") as e:
        Episode.open(missing)
    assert e.value.path == missing
    text = tmp_path / "text.hdf5"
    text.write_text("hello")
    with pytest.raises(EpisodeError, match="not an HDF5 file"):
        Episode.open(text)
    foreign = tmp_path / "foreign.hdf5"
    with h5py.File(foreign, "w") as f:
        f["observations/qpos"] = np.zeros((3, 14))
    with pytest.raises(EpisodeError, match="foreign") as e:
        Episode.open(foreign)
    assert str(foreign) in str(e.value)
    future = tmp_path / "future.hdf5"
    _write(future, n=2)
    with h5py.File(future, "r+") as f:
        f.attrs["schema"] = "vitac-episode/99"
    with pytest.raises(EpisodeError, match="version"):
        Episode.open(future)
    good = tmp_path / "good.hdf5"
    _write(good, n=4)
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(EpisodeError) as e:
        Episode.open(cut)
    assert e.value.path == cut


def test_inconsistent_lengths_refused(tmp_path):
    """A complete file whose datasets disagree with n_frames is refused, naming the dataset."""
    path = tmp_path / "ep.hdf5"
    _write(path, n=4)
    with h5py.File(path, "r+") as f:
        f["observations/gripper"].resize((3, 2))
    with pytest.raises(EpisodeError, match="observations/gripper"):
        Episode.open(path)


@pytest.mark.parametrize("field,value", [
    ("top", np.zeros((48, 64, 3), np.float32)),
    ("top", np.zeros((48, 64), np.uint8)),
    ("tactile", np.zeros((41, 40, 3), np.uint8)),
    ("ee_pose", np.zeros(13)),
    ("ee_pose", np.full(14, np.nan)),
    ("ee_pose[3:7]", None),
    ("joint_positions", np.zeros(7)),
    ("gripper", "wide"),
    ("qpos", np.zeros(15)),
    ("action", np.zeros((2, 16))),
    ("action_joint", np.zeros(3)),
    ("timestamp", -1.0),
    ("sim.offset", np.zeros(3)),
    ("predictions key", None),
])
def test_bad_append_names_the_field(tmp_path, field, value):
    """An invalid appended field raises InputError naming it, and the writer stays usable."""
    rng = np.random.default_rng(0)
    w = EpisodeWriter(tmp_path / "ep.hdf5", _meta())
    w.append(**_frame(rng, 0))
    fr = _frame(rng, 1)
    if field == "ee_pose[3:7]":
        fr["ee_pose"][3:7] = [2.0, 0, 0, 0]
    elif field == "sim.offset":
        fr["sim"]["offset"] = value
    elif field == "predictions key":
        fr["predictions"] = {"a/b": 1.0}
    elif field == "timestamp":
        fr["timestamp"] = 0.0  # not after the previous 0.001
    else:
        fr[field] = value
    with pytest.raises(InputError) as exc:
        w.append(**fr)
    assert exc.value.name.startswith(field.split(" ")[0].split("[")[0].split(".")[0])
    assert w.append(**_frame(rng, 2)) == 1
    assert w.close().exists()
    with Episode.open(tmp_path / "ep.hdf5") as ep:
        assert len(ep) == 2


def test_keys_appearing_late_are_nan_padded(tmp_path):
    """A sim/predictions key first given on frame k reads NaN on earlier frames and frames without it."""
    path = tmp_path / "ep.hdf5"
    rng = np.random.default_rng(0)
    with EpisodeWriter(path, _meta(), flush_every=2) as w:
        for i in range(6):
            fr = _frame(rng, i)
            fr["predictions"] = {"completion": np.full(3, i / 10)} if i in (3, 4) else None
            fr["action_joint"] = None
            w.append(**fr)
    with Episode.open(path) as ep:
        c = ep.predictions["completion"]
        assert c.shape == (6, 3)
        assert np.all(np.isnan(c[[0, 1, 2, 5]])) and np.allclose(c[3], 0.3)
        assert ep.action_joint is None


def test_existing_files_not_overwritten(tmp_path):
    """A writer refuses an existing final file or partial unless overwrite=True."""
    path = tmp_path / "ep.hdf5"
    _write(path, n=2)
    with pytest.raises(EpisodeError, match="already exists"):
        EpisodeWriter(path, _meta())
    EpisodeWriter(path, _meta(), overwrite=True).discard()
    assert path.exists()


def test_bad_codec_is_config_error(tmp_path):
    """An unknown codec name is a ConfigError naming the camera."""
    with pytest.raises(ConfigError, match="tactile"):
        EpisodeWriter(tmp_path / "ep.hdf5", _meta(), tactile="webp")


def test_write_labels_round_trip_and_atomic(tmp_path, monkeypatch):
    """write_labels stores /labels readable by Episode; a failure mid-write leaves the file untouched."""
    path = tmp_path / "ep.hdf5"
    _write(path, n=5)
    uv = np.array([[1.0, 2.0], [np.nan, np.nan], [3, 4], [5, 6], [7, 8]])
    labels = Labels(contact_uv=uv, completion=np.linspace(0, 1, 5), centre_weight=np.full(5, 0.5),
                    info={"rule": "test"})
    write_labels(path, labels)
    with Episode.open(path) as ep:
        np.testing.assert_array_equal(ep.labels.contact_uv, uv)
        np.testing.assert_allclose(ep.labels.completion, labels.completion)
        assert ep.labels.info == {"rule": "test"}
    before = path.read_bytes()
    with pytest.raises(InputError, match="length"):
        write_labels(path, Labels(contact_uv=uv[:3], completion=np.zeros(3), centre_weight=np.ones(3)))

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr("vitac.runtime.episode.maintenance.os.replace", boom)
    with pytest.raises(OSError):
        write_labels(path, Labels(contact_uv=uv, completion=np.zeros(5), centre_weight=np.ones(5)))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.hdf5"]


def test_labels_validation_names_field():
    """Labels with mismatched shapes or out-of-range completion raise InputError naming the array."""
    with pytest.raises(InputError, match="contact_uv"):
        Labels(contact_uv=np.zeros((3, 3)), completion=np.zeros(3), centre_weight=np.ones(3))
    with pytest.raises(InputError, match="completion"):
        Labels(contact_uv=np.zeros((3, 2)), completion=np.array([0, 2.0, 0]), centre_weight=np.ones(3))


def test_list_episodes_skips_partials(tmp_path):
    """list_episodes returns complete-named .hdf5 files sorted, never .partial files."""
    _write(tmp_path / "b.hdf5", n=1)
    _write(tmp_path / "a.hdf5", n=1)
    (tmp_path / "c.hdf5.partial").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("x")
    assert [p.name for p in list_episodes(tmp_path)] == ["a.hdf5", "b.hdf5"]
    with pytest.raises(EpisodeError):
        list_episodes(tmp_path / "missing")


def test_events_written_as_json_per_event(tmp_path):
    """Each event is one JSON string in /events, readable without vitac."""
    path = tmp_path / "ep.hdf5"
    _write(path, n=2)
    with h5py.File(path, "r") as f:
        ev = [json.loads(e) for e in f["events"].asstr()[()]]
    assert ev[0]["kind"] == "note"


CRASHING_WRITER = """
import sys, time
import numpy as np
from vitac.runtime.episode import EpisodeMeta, EpisodeWriter
w = EpisodeWriter(sys.argv[1], EpisodeMeta(sim=True, object="cable", object_kind="1d"), flush_every=5)
ee = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, 0.0, 0.2, 1, 0, 0, 0.0])
img = np.full((16, 16, 3), 7, np.uint8)
for i in range(12):
    w.append(top=img, tactile=img, ee_pose=ee, joint_positions=np.zeros(14), gripper=np.zeros(2),
             qpos=np.r_[ee, 0, 0], action=np.r_[ee, 0, 0], sim={"i": i})
print("ready", flush=True)
time.sleep(60)
"""


def test_killed_writer_leaves_recoverable_partial(tmp_path):
    """A live recording reads with allow_partial; after SIGKILL its .partial recovers the flushed frames."""
    import signal
    import subprocess
    import sys

    path = tmp_path / "ep.hdf5"
    proc = subprocess.Popen([sys.executable, "-c", CRASHING_WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with pytest.raises(EpisodeError, match="another process|closing mark"):
            Episode.open(partial_path(path))
        with Episode.open(partial_path(path), allow_partial=True) as live:  # a recording in progress
            assert len(live) == 11  # the first frame at once, then two flushes of 5
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert not path.exists()
    with Episode.open(recover(partial_path(path))) as ep:
        assert len(ep) == 11  # 1 + two flushes of 5; the last buffered frame died with the process
        np.testing.assert_array_equal(ep.sim["i"], np.arange(11))
        assert ep.image("top", 10).shape == (16, 16, 3)


def test_update_episode_is_atomic_and_serialised(tmp_path):
    """update_episode keeps the original on error, and concurrent updates never lose each other's change."""
    import threading

    from vitac.runtime.episode import update_episode

    path = tmp_path / "ep.hdf5"
    _write(path, n=2)
    with pytest.raises(RuntimeError):
        with update_episode(path) as f:
            f.attrs["half_done"] = True
            raise RuntimeError("boom")
    with h5py.File(path, "r") as f:
        assert "half_done" not in f.attrs
    holding, b_entered, release = threading.Event(), threading.Event(), threading.Event()

    def first():
        with update_episode(path) as f:
            holding.set()
            release.wait(10)
            f.attrs["first"] = 1

    def second():
        holding.wait(10)
        with update_episode(path) as f:
            b_entered.set()
            f.attrs["second"] = 2

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    assert holding.wait(10)
    assert not b_entered.wait(0.2)  # the second update waits for the first
    release.set()
    for t in threads:
        t.join(10)
    with h5py.File(path, "r") as f:
        assert f.attrs["first"] == 1 and f.attrs["second"] == 2
    with pytest.raises(EpisodeError):
        with update_episode(tmp_path / "missing.hdf5"):
            pass
