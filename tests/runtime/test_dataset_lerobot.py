"""Tests of the LeRobotDataset v3.0 export and import (runtime/datasets/, runtime/cli/dataset.py)."""
from __future__ import annotations

import json
import shutil
import textwrap

import numpy as np
import pytest

from vitac.cli import main
from vitac.runtime.config import build_config
from vitac.runtime.contact.config import ContactConfig
from vitac.runtime.contact.extractor import ContactExtractor
from vitac.runtime.datasets.lerobot_export import ExportOptions, export_lerobot
from vitac.runtime.datasets.lerobot_import import LeRobotMapping, import_lerobot, load_mapping
from vitac.runtime.datasets.lerobot_schema import LeRobotFormatError, check_dataset
from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter, list_episodes
from vitac.runtime.errors import ConfigError, InputError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.sim.collect import collect

pa = pytest.importorskip("pyarrow")
import pyarrow.parquet as pq  # noqa: E402

TOP, TACTILE = "observation.images.top", "observation.images.tactile"


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    """Two labelled simulator demonstrations (a 1D and a 2D object), small images."""
    d = tmp_path_factory.mktemp("episodes")
    paths, _ = collect(d, ["shoelace", "towel"], 1, seed=11, progress=False, image_size=48, tactile_size=96)
    return d, paths


@pytest.fixture(scope="module")
def exported(episodes, tmp_path_factory):
    """The episodes exported with the default options (AV1, crf 30)."""
    out = tmp_path_factory.mktemp("lerobot") / "ds"
    report = export_lerobot(episodes[0], out)
    return out, report


@pytest.fixture(scope="module")
def imported(exported, tmp_path_factory):
    """The export imported back into episode files."""
    d = tmp_path_factory.mktemp("reimported")
    return import_lerobot(exported[0], d)


def test_export_follows_the_lerobot_v3_schema(episodes, exported):
    """The export passes the schema check and holds every episode, frame, feature and file LeRobot expects."""
    out, report = exported
    check = check_dataset(out)
    lengths = []
    for p in episodes[1]:
        with Episode.open(p) as ep:
            lengths.append(len(ep))
    info = check.info
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["robot_type"] == "yumi"
    assert info["total_episodes"] == 2 and info["total_frames"] == sum(lengths) == report.frames
    assert info["splits"] == {"train": "0:2"} and info["total_tasks"] == 2
    f = info["features"]
    assert f["observation.state"]["dtype"] == "float32" and f["observation.state"]["shape"] == [16]
    assert f["observation.state"]["names"][:3] == ["left_x", "left_y", "left_z"]
    for key in (TOP, TACTILE):
        assert f[key]["dtype"] == "video" and f[key]["info"]["video.codec"] == "av1"
        assert f[key]["info"]["video.pix_fmt"] == "yuv420p" and f[key]["info"]["video.fps"] == 30
    assert f[TOP]["shape"] == [48, 48, 3] and f[TACTILE]["shape"] == [96, 96, 3]
    for extra in ("labels.completion", "labels.contact_uv", "labels.centre_weight", "observation.ee_pose",
                  "observation.joint_positions", "observation.gripper", "vitac.state_float64"):
        assert extra in f
    assert list(f)[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert data.schema.field("observation.state").type == pa.list_(pa.float32(), 16)
    assert data.schema.field("timestamp").type == pa.float32()
    assert data.column("index").to_pylist() == list(range(sum(lengths)))
    assert [e["length"] for e in check.episodes] == lengths
    assert check.episodes[1][f"videos/{TOP}/from_timestamp"] == pytest.approx(lengths[0] / 30)
    assert check.tasks == {0: "trace the shoelace", 1: "trace the towel"}
    assert np.array(check.stats[TOP]["mean"]).shape == (3, 1, 1)
    assert check.stats["observation.state"]["count"] == [sum(lengths)]
    assert (out / "meta/vitac/tactile_reference/episode-000001.png").is_file()
    assert not out.with_name("ds.partial").exists()


def _rewrite_parquet(path, fn):
    t = pq.read_table(path)
    pq.write_table(fn(t), path)


@pytest.mark.parametrize("breakage, field", [
    ("version", "codebase_version"),
    ("fps", "video.fps"),
    ("column", "columns"),
    ("state_type", "column observation.state"),
    ("episode_index", "dataset_from/to_index"),
    ("tasks", "file"),
])
def test_schema_check_names_the_file_and_field_that_break(exported, tmp_path, breakage, field):
    """Each broken fact of a copy of the export is refused, naming its file and field."""
    ds = tmp_path / "ds"
    shutil.copytree(exported[0], ds)
    info_path = ds / "meta/info.json"
    info = json.loads(info_path.read_text())
    if breakage == "version":
        info["codebase_version"] = "v2.1"
    elif breakage == "fps":
        info["fps"] = 15
        info["features"][TOP]["info"]["video.fps"] = 15
    if breakage in ("version", "fps"):
        info_path.write_text(json.dumps(info))
    data = ds / "data/chunk-000/file-000.parquet"
    if breakage == "column":
        _rewrite_parquet(data, lambda t: t.drop_columns(["labels.completion"]))
    elif breakage == "state_type":
        _rewrite_parquet(data, lambda t: t.set_column(0, "observation.state", t.column(0).cast(pa.list_(pa.float64()))))
    elif breakage == "episode_index":
        _rewrite_parquet(ds / "meta/episodes/chunk-000/file-000.parquet",
                         lambda t: t.set_column(t.column_names.index("dataset_from_index"), "dataset_from_index",
                                                pa.array([0, 5], pa.int64())))
    elif breakage == "tasks":
        (ds / "meta/tasks.parquet").unlink()
    with pytest.raises(LeRobotFormatError) as err:
        check_dataset(ds)
    assert field in err.value.field or field in str(err.value)
    assert str(ds) in str(err.value)


def test_round_trip_state_action_labels_and_metadata_exact(episodes, imported):
    """Re-imported episodes carry the same state, action, poses, times, labels, reference, meta and outcome, bit for bit."""
    assert [p.name for p in imported.files] == [p.name for p in episodes[1]]
    assert imported.sources["state"] == "vitac.state_float64"
    for a_path, b_path in zip(episodes[1], imported.files):
        with Episode.open(a_path) as a, Episode.open(b_path) as b:
            for name in ("qpos", "action", "ee_pose", "joint_positions", "gripper", "timestamps",
                         "action_cartesian", "action_joint"):
                np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
            for name in ("contact_uv", "completion", "centre_weight", "contact_world"):
                np.testing.assert_array_equal(getattr(b.labels, name), getattr(a.labels, name), err_msg=name)
            np.testing.assert_array_equal(b.tactile_reference, a.tactile_reference)
            assert b.meta == a.meta and b.outcome == a.outcome and b.events == a.events
            assert b.labels.info == json.loads(json.dumps(a.labels.info))


def test_float32_state_is_the_recorded_state_rounded(episodes, exported):
    """LeRobot's float32 ``observation.state``/``action`` are our float64 values rounded to nearest."""
    t = pq.read_table(exported[0] / "data/chunk-000/file-000.parquet")
    with Episode.open(episodes[1][0]) as ep:
        n = len(ep)
        state = np.array(t.column("observation.state").to_pylist()[:n], dtype=np.float32)
        action = np.array(t.column("action").to_pylist()[:n], dtype=np.float32)
        np.testing.assert_array_equal(state, ep.qpos.astype(np.float32))
        np.testing.assert_array_equal(action, ep.action.astype(np.float32))
        assert not np.array_equal(state.astype(float), ep.qpos)  # float32 alone would not be exact


def _psnr_mae(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    d = a.astype(float) - b.astype(float)
    return 10 * np.log10(255.0 ** 2 / np.mean(d ** 2)), float(np.mean(np.abs(d)))


def test_round_trip_images_within_the_codec_error(episodes, imported):
    """Decoded AV1 frames are within the codec's error of the recorded ones (PSNR >= 30 dB, mean error <= 6 levels)."""
    for a_path, b_path in zip(episodes[1], imported.files):
        with Episode.open(a_path) as a, Episode.open(b_path) as b:
            for cam in ("top", "tactile"):
                psnr, mae = _psnr_mae(a.images(cam), b.images(cam))
                print(f"{a_path.name} {cam}: PSNR {psnr:.2f} dB, mean abs error {mae:.2f} levels")
                assert psnr >= 30.0 and mae <= 6.0, (cam, psnr, mae)
                assert b.images(cam).shape == a.images(cam).shape


def test_round_trip_contact_shifts_at_most_one_pixel(episodes, imported):
    """Contact extracted from the re-imported tactile frames (same reference) moves <= 1 px, on the same frames."""
    shifts, frames, disagree = [], 0, 0
    for a_path, b_path in zip(episodes[1], imported.files):
        with Episode.open(a_path) as a, Episode.open(b_path) as b:
            cfg = build_config(ContactConfig, a.meta.extra.get("contact"))
            ea = ContactExtractor(cfg, reference=a.tactile_reference)
            eb = ContactExtractor(cfg, reference=b.tactile_reference)
            for i in range(len(a)):
                ca, cb = ea.extract(a.image("tactile", i)), eb.extract(b.image("tactile", i))
                frames += 1
                if (ca is None) != (cb is None):
                    disagree += 1
                elif ca is not None:
                    shifts.append(float(np.hypot(ca.u - cb.u, ca.v - cb.v)))
    s = np.array(shifts)
    print(f"contact shift over {len(s)} frames: median {np.median(s):.3f}, max {s.max():.3f} px; "
          f"presence differs on {disagree}/{frames}")
    assert len(s) > 0.9 * frames and disagree <= 0.01 * frames
    assert s.max() <= 1.0


def _foreign(exported, tmp_path):
    """A copy of the export as another lab's recording would be: other camera names, no vitac extras."""
    rename = {TOP: "observation.images.cam_high", TACTILE: "observation.images.gelsight",
              "observation.joint_positions": "observation.joints"}
    drop = [k for k in json.loads((exported / "meta/info.json").read_text())["features"]
            if k.startswith(("vitac.", "labels.")) or k in ("observation.ee_pose", "observation.gripper")]
    ds = tmp_path / "foreign"
    shutil.copytree(exported, ds)
    shutil.rmtree(ds / "meta/vitac")
    info = json.loads((ds / "meta/info.json").read_text())
    info["features"] = {rename.get(k, k): v for k, v in info["features"].items() if k not in drop}
    (ds / "meta/info.json").write_text(json.dumps(info))
    for old, new in rename.items():
        if old.startswith("observation.images"):
            (ds / "videos" / old).rename(ds / "videos" / new)

    def cols(t, prefix=""):
        t = t.drop_columns([c for c in t.column_names if any(c == prefix + d or c.startswith(f"{prefix}{d}/")
                                                             for d in drop)])
        names = []
        for c in t.column_names:
            for old, new in rename.items():
                c = c.replace(old, new)
            names.append(c)
        return t.rename_columns(names)

    _rewrite_parquet(ds / "data/chunk-000/file-000.parquet", cols)
    _rewrite_parquet(ds / "meta/episodes/chunk-000/file-000.parquet",
                     lambda t: cols(cols(t, "stats/"), "videos/"))
    return ds


def test_import_foreign_dataset_through_a_mapping_file(episodes, exported, tmp_path):
    """A dataset with other camera names and no vitac extras imports through a YAML mapping; the state is float32's."""
    ds = _foreign(exported[0], tmp_path)
    check_dataset(ds, videos=False, strict=False)
    m = tmp_path / "mapping.yaml"
    m.write_text(textwrap.dedent("""\
        state: observation.state
        action: action
        top: observation.images.cam_high
        tactile: observation.images.gelsight
        joint_positions: observation.joints
        state_space: cartesian
        object_kind: 1d
    """))
    report = import_lerobot(ds, tmp_path / "eps", load_mapping(m))
    assert report.sources["state"] == "observation.state" and report.sources["ee_pose"] == "observation.state[0:14]"
    with Episode.open(episodes[1][0]) as a, Episode.open(report.files[0]) as b:
        assert b.meta.object == "shoelace" and not b.meta.sim and b.labels is None
        np.testing.assert_array_equal(b.qpos, a.qpos.astype(np.float32).astype(np.float64))
        np.testing.assert_array_equal(b.joint_positions, a.joint_positions)
        np.testing.assert_allclose(b.ee_pose, a.ee_pose, atol=1e-6)
        assert _psnr_mae(a.images("tactile"), b.images("tactile"))[0] >= 30.0
    with pytest.raises(ConfigError, match="mapping.joint_positions"):
        import_lerobot(ds, tmp_path / "eps2", LeRobotMapping(top="observation.images.cam_high",
                                                             tactile="observation.images.gelsight",
                                                             state_space="cartesian"))
    with pytest.raises(LeRobotFormatError, match="mapping.top.*cam_high"):
        import_lerobot(ds, tmp_path / "eps3")
    assert list((tmp_path / "eps2").iterdir()) == [] and not (tmp_path / "eps3").exists()  # nothing half-written


def test_mapping_file_errors_name_the_file_and_field(tmp_path):
    """An unknown mapping key or a bad state space is a ConfigError naming the key and the file."""
    m = tmp_path / "m.yaml"
    m.write_text("stat: observation.state\n")
    with pytest.raises(ConfigError) as err:
        load_mapping(m)
    assert err.value.field == "stat" and str(m) in str(err.value)
    m.write_text("state_space: polar\n")
    with pytest.raises(ConfigError, match="state_space"):
        load_mapping(m)


def test_import_of_a_non_dataset_names_the_missing_file(tmp_path):
    """A directory without ``meta/info.json`` is refused naming that file."""
    (tmp_path / "empty").mkdir()
    with pytest.raises(LeRobotFormatError, match="info.json"):
        import_lerobot(tmp_path / "empty", tmp_path / "out")


def test_file_size_limits_split_episodes_over_files(episodes, tmp_path):
    """With tiny file limits every episode gets its own data and video files; the dataset still checks and imports."""
    out = tmp_path / "split"
    export_lerobot(episodes[0], out, ExportOptions(data_files_size_in_mb=1e-6, video_files_size_in_mb=1e-6))
    check = check_dataset(out)
    assert [(e["data/file_index"], e[f"videos/{TOP}/file_index"]) for e in check.episodes] == [(0, 0), (1, 1)]
    assert check.episodes[1][f"videos/{TOP}/from_timestamp"] == 0.0
    rep = import_lerobot(out, tmp_path / "eps")
    with Episode.open(episodes[1][1]) as a, Episode.open(rep.files[1]) as b:
        np.testing.assert_array_equal(b.qpos, a.qpos)
        assert _psnr_mae(a.images("top"), b.images("top"))[0] >= 30.0


def _tiny_episode(path, size=(48, 48), fps=30.0, n=4, state_space="cartesian"):
    meta = EpisodeMeta(fps=fps, sim=True, object="cable", object_kind="1d", state_space=state_space)
    kin = YumiKinematics()
    with EpisodeWriter(path, meta) as w:
        for i in range(n):
            img = np.full(size + (3,), 10 * i, np.uint8)
            q = 0.1 * np.sin(np.arange(14) + i)
            ee, grip = kin.ee_pose(q), np.array([0.01, 0.02])
            state = np.r_[q, grip] if state_space == "joint" else np.r_[ee, grip]
            w.append(top=img, tactile=img, ee_pose=ee, joint_positions=q, gripper=grip, qpos=state, action=state)


def test_import_joint_state_derives_poses_by_forward_kinematics(tmp_path):
    """A foreign joint-space dataset without poses imports with TCP poses from YuMi FK of its (float32) joints."""
    _tiny_episode(tmp_path / "a.hdf5", n=5, state_space="joint")
    export_lerobot(tmp_path / "a.hdf5", tmp_path / "ds")
    ds = _foreign(tmp_path / "ds", tmp_path)
    rep = import_lerobot(ds, tmp_path / "eps", LeRobotMapping(top="observation.images.cam_high",
                                                              tactile="observation.images.gelsight",
                                                              state_space="joint"))
    assert rep.sources["ee_pose"].startswith("YuMi forward kinematics")
    with Episode.open(tmp_path / "a.hdf5") as a, Episode.open(rep.files[0]) as b:
        assert b.meta.state_space == "joint"
        np.testing.assert_array_equal(b.joint_positions, a.joint_positions.astype(np.float32).astype(float))
        np.testing.assert_allclose(b.ee_pose, a.ee_pose, atol=1e-6)
        np.testing.assert_allclose(b.gripper, a.gripper, atol=1e-8)


@pytest.mark.parametrize("kw, field", [({"size": (47, 48)}, "image size"), ({"fps": 29.97}, "fps")])
def test_export_refuses_what_lerobot_cannot_hold(tmp_path, kw, field):
    """An odd image size (yuv420p) or a non-integer rate is refused naming the file and field; nothing is left."""
    _tiny_episode(tmp_path / "a.hdf5", **kw)
    with pytest.raises(InputError, match=field):
        export_lerobot(tmp_path, tmp_path / "out")
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.partial").exists()


def test_cli_export_import_check(tmp_path, capsys):
    """``vitac dataset export|check|import`` round-trip an unlabelled episode; an existing OUT exits 1 with one line."""
    eps = tmp_path / "eps"
    eps.mkdir()
    _tiny_episode(eps / "a.hdf5", n=6)
    out = tmp_path / "ds"
    assert main(["dataset", "export", "--format", "lerobot", str(eps), str(out), "--vcodec", "h264", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["episodes"] == 1 and report["frames"] == 6 and "labels.completion" not in report["features"]
    assert main(["dataset", "check", str(out)]) == 0
    assert "v3.0, 1 episodes, 6 frames" in capsys.readouterr().out
    assert main(["dataset", "export", str(eps), str(out)]) == 1
    err = capsys.readouterr().err
    assert "exists" in err and "Traceback" not in err
    assert main(["dataset", "import", str(out), str(tmp_path / "back")]) == 0
    (back,) = list_episodes(tmp_path / "back")
    with Episode.open(eps / "a.hdf5") as a, Episode.open(back) as b:
        np.testing.assert_array_equal(b.qpos, a.qpos)
        assert b.labels is None
        assert check_dataset(out).info["features"][TOP]["info"]["video.codec"] == "h264"


def test_datasets_modules_import_without_pyarrow_or_av(torch_free):
    """Every runtime/datasets module imports where pyarrow and av are absent; using one names the extra."""
    r = torch_free(textwrap.dedent("""
        import importlib.abc, sys
        class _NoExtras(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("pyarrow", "av"):
                    raise ImportError(name)
        sys.meta_path.insert(0, _NoExtras())
        import vitac.runtime.datasets.lerobot_export, vitac.runtime.datasets.lerobot_import
        import vitac.runtime.datasets.video, vitac.runtime.cli.dataset
        from vitac.runtime.datasets.lerobot_schema import LeRobotFormatError, check_dataset
        try:
            check_dataset(".")
        except LeRobotFormatError as exc:
            print(exc)
    """))
    assert r.returncode == 0, r.stderr
    assert "pip install vitac-tracing[datasets]" in r.stdout


# --------------------------------------------------------------------------- a dataset LeRobot wrote
#: ``lerobot_v30_lab_cable.zip``: a LeRobotDataset v3.0 written by LeRobot's own recorder
#: (lerobot 0.4.4, datasets 4.8.5, PyAV 15.1, SVT-AV1 defaults), as another lab would record:
#: ``LeRobotDataset.create("lab/cable", fps=30, robot_type="yumi", features={observation.state,
#: action: float32 (16,) joint names; observation.images.cam_high, observation.images.gelsight:
#: video (64, 64, 3)})``, then ``add_frame`` the frames of :func:`_lab_frame` with task
#: ``"trace the cable"`` and ``save_episode`` for episodes of 8 and 6 frames, ``finalize``.
LAB_ZIP = __import__("pathlib").Path(__file__).with_name("lerobot_v30_lab_cable.zip")
LAB_MAPPING = {"top": "observation.images.cam_high", "tactile": "observation.images.gelsight", "state_space": "joint"}


def _lab_frame(ep: int, i: int) -> dict:
    """Frame ``i`` of episode ``ep`` as given to LeRobot's recorder (smooth patterns, a moving blob)."""
    t = ep * 10 + i
    q = 0.1 * np.sin(np.arange(14) + 0.3 * t)
    yy, xx = np.mgrid[0:64, 0:64]
    top = np.stack([(xx * 3 + t * 4) % 256, (yy * 3) % 256, np.full_like(xx, 90)], -1).astype(np.uint8)
    blob = np.exp(-((xx - 20 - 2 * i) ** 2 + (yy - 32) ** 2) / 60.0)
    tactile = np.clip(np.stack([120 + 100 * blob, 110 + 90 * blob, 100 + 80 * blob], -1), 0, 255).astype(np.uint8)
    return {"state": np.r_[q, 0.01, 0.02].astype(np.float32), "action": np.r_[q + 0.01, 0.01, 0.02].astype(np.float32),
            "top": top, "tactile": tactile}


@pytest.fixture(scope="module")
def lab_dataset(tmp_path_factory):
    """The LeRobot-written dataset, unpacked."""
    import zipfile

    d = tmp_path_factory.mktemp("lab") / "lab_cable"
    with zipfile.ZipFile(LAB_ZIP) as z:
        z.extractall(d)
    return d


def test_schema_check_accepts_what_lerobot_itself_wrote(lab_dataset):
    """The strict schema check passes a dataset LeRobot's recorder wrote: it encodes LeRobot's facts, not our exporter's."""
    check = check_dataset(lab_dataset)
    assert check.info["total_frames"] == 14 and [e["length"] for e in check.episodes] == [8, 6]
    assert check.video_keys == ["observation.images.cam_high", "observation.images.gelsight"]
    assert check.tasks == {0: "trace the cable"}


def test_import_a_dataset_lerobot_recorded(lab_dataset, tmp_path):
    """LeRobot's own recording imports through a mapping: float32 state exact, poses by YuMi FK, frames within the codec's error."""
    rep = import_lerobot(lab_dataset, tmp_path / "eps", LeRobotMapping(**LAB_MAPPING))
    assert [p.name for p in rep.files] == ["episode_000000.hdf5", "episode_000001.hdf5"]
    kin = YumiKinematics()
    for ep, path in enumerate(rep.files):
        with Episode.open(path) as b:
            assert b.meta.object == "cable" and b.meta.state_space == "joint" and len(b) == (8, 6)[ep]
            for i in range(len(b)):
                want = _lab_frame(ep, i)
                np.testing.assert_array_equal(b.qpos[i], want["state"].astype(float))
                np.testing.assert_array_equal(b.action[i], want["action"].astype(float))
                np.testing.assert_allclose(b.ee_pose[i], kin.ee_pose(want["state"][:14].astype(float)), atol=1e-12)
                for cam in ("top", "tactile"):
                    psnr, _ = _psnr_mae(want[cam], b.image(cam, i))
                    assert psnr >= 30.0, (ep, i, cam, psnr)
            np.testing.assert_allclose(b.timestamps, np.arange(len(b)) / 30.0, atol=1e-6)
