"""`vitac episode info|show|recover` and `vitac label` on small synthetic episodes."""
from __future__ import annotations

import json

import cv2
import numpy as np

from vitac.cli import main
from vitac.runtime.contact_sheet import frame_indices, render_contact_sheet
from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter, partial_path

SIZE = 120


def _tactile(rng: np.random.Generator, uv) -> np.ndarray:
    img = np.array([90.0, 81.0, 99.0], np.float32) + rng.normal(0, 2.0, (SIZE, SIZE, 3))
    if uv is not None:
        mask = np.zeros((SIZE, SIZE), np.uint8)
        cv2.ellipse(mask, (int(uv[0]), int(uv[1])), (14, 7), 0, 0, 360, 255, -1, cv2.LINE_AA)
        img += (mask.astype(np.float32) / 255.0 * 70)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _episode(path, n=10, contact=True, close=True):
    rng = np.random.default_rng(0)
    meta = EpisodeMeta(sim=True, object="towel", object_kind="2d", notes="cli test")
    w = EpisodeWriter(path, meta, flush_every=4)
    for t in range(n):
        ee = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, 0.05 - 0.02 * t, 0.2, 1, 0, 0, 0])
        g = np.array([0.0, 0.01])
        top = np.full((60, 80, 3), 40, np.uint8)
        cv2.circle(top, (10 + 6 * t, 30), 5, (255, 200, 0), -1)
        w.append(top=top, tactile=_tactile(rng, (60, 50 + t) if contact and t != 3 else None), ee_pose=ee,
                 joint_positions=np.zeros(14), gripper=g, qpos=np.concatenate([ee, g]),
                 action=np.concatenate([ee, g]), sim={"arc_length": 0.02 * t})
    w.add_event(0.2, "fault", "contact lost", frames=1)
    w.set_outcome({"outcome": "success", "success_time_s": float("nan")})
    return w.close() if close else w


def test_info_json_reports_summary(tmp_path, capsys):
    """`episode info --json` prints one JSON document with length, codecs, bytes per frame and outcome."""
    path = _episode(tmp_path / "ep.hdf5")
    assert main(["episode", "info", str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 10 and s["complete"] and s["meta"]["object"] == "towel"
    assert s["cameras"]["top"]["codec"] == "jpeg" and s["cameras"]["tactile"]["codec"] == "png"
    assert s["cameras"]["tactile"]["width"] == SIZE and s["cameras"]["tactile"]["bytes_per_frame"]["median"] > 0
    assert s["outcome"] == {"outcome": "success", "success_time_s": None}  # strict JSON: NaN -> null
    assert s["events"]["count"] == 1
    assert s["sim_keys"] == ["arc_length"] and s["labels"] is None
    assert abs(s["duration_s"] - 10 / 30) < 1e-9


def test_info_text_and_errors(tmp_path, capsys):
    """`episode info` prints a readable summary; a missing file is exit 1 with the path in the message."""
    path = _episode(tmp_path / "ep.hdf5")
    assert main(["episode", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "towel" in out and "kB/frame" in out and "none (run `vitac label`)" in out
    assert main(["episode", "info", str(tmp_path / "missing.hdf5")]) == 1
    assert "missing.hdf5" in capsys.readouterr().err


def test_label_writes_labels_then_skips(tmp_path, capsys):
    """`vitac label DIR` labels every file, skips labelled ones, relabels with --force, reports failures."""
    _episode(tmp_path / "a.hdf5")
    _episode(tmp_path / "b.hdf5")
    _episode(tmp_path / "none.hdf5", n=3, contact=False)
    assert main(["label", str(tmp_path), "--json"]) == 1  # none.hdf5 has no contact
    s = json.loads(capsys.readouterr().out)
    assert [e["path"].rsplit("/", 1)[1] for e in s["labelled"]] == ["a.hdf5", "b.hdf5"]
    assert len(s["failed"]) == 1 and "no contact" in s["failed"][0]["error"]
    with Episode.open(tmp_path / "a.hdf5") as ep:
        lab = ep.labels
        assert lab is not None and lab.completion[-1] == 1.0 and not lab.has_contact[3]
        assert lab.completion[3] == lab.completion[2] and np.all(np.diff(lab.completion) >= 0)
    (tmp_path / "none.hdf5").unlink()
    assert main(["label", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert len(s["skipped"]) == 2 and not s["labelled"]
    assert main(["label", str(tmp_path / "a.hdf5"), "--force"]) == 0
    assert "1 labelled" in capsys.readouterr().out
    assert main(["label", str(tmp_path), "--force", "--workers", "2", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["labelled"]) == 2
    assert main(["episode", "info", str(tmp_path / "a.hdf5"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["labels"]["completion_max"] == 1.0 and info["labels"]["contact_fraction"] == 0.9


def test_show_writes_png_contact_sheet(tmp_path, capsys):
    """`episode show --out sheet.png` writes a PNG holding N tiles, and no temporary file remains."""
    path = _episode(tmp_path / "ep.hdf5")
    out = tmp_path / "sheet.png"
    assert main(["episode", "show", str(path), "--out", str(out), "--frames", "4", "--tile-height", "64"]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 2 * 64 and img.shape[1] >= 640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.hdf5", "sheet.png"]


def test_contact_sheet_draws_contact_on_tactile(tmp_path):
    """The contact sheet draws the contact marker (green) on tactile tiles that have a contact."""
    path = _episode(tmp_path / "ep.hdf5", n=4)
    with Episode.open(path) as ep:
        sheet = render_contact_sheet(ep, frames=4, tile_height=SIZE)
    green = (sheet[..., 1] > 200) & (sheet[..., 0] < 80) & (sheet[..., 2] < 100)
    assert green.sum() > 50
    np.testing.assert_array_equal(frame_indices(100, 5), [0, 25, 50, 74, 99])
    np.testing.assert_array_equal(frame_indices(3, 8), [0, 1, 2])


def test_recover_command_finalises_partial(tmp_path, capsys):
    """`episode recover FILE.partial` turns an abandoned recording into a complete file."""
    w = _episode(tmp_path / "ep.hdf5", n=9, close=False)
    w.abandon()
    assert main(["episode", "info", str(partial_path(tmp_path / "ep.hdf5"))]) == 1
    assert "closing mark" in capsys.readouterr().err
    assert main(["episode", "recover", str(partial_path(tmp_path / "ep.hdf5"))]) == 0
    with Episode.open(tmp_path / "ep.hdf5") as ep:
        assert len(ep) == 9 and ep.outcome["outcome"] == "success"


def test_label_contact_config_file_is_applied(tmp_path, capsys):
    """`vitac label --contact-config` builds the extractor from the YAML (an impossible threshold finds nothing)."""
    _episode(tmp_path / "a.hdf5", n=3)
    cfg = tmp_path / "contact.yaml"
    cfg.write_text("threshold: 255\n")
    assert main(["label", str(tmp_path), "--json", "--contact-config", str(cfg)]) == 1
    s = json.loads(capsys.readouterr().out)
    assert "no contact" in s["failed"][0]["error"]
    cfg.write_text("threshhold: 3\n")
    assert main(["label", str(tmp_path), "--contact-config", str(cfg)]) == 1
    assert "threshhold" in capsys.readouterr().err


def test_info_verify_finds_a_corrupt_frame(tmp_path, capsys):
    """`episode info --verify` decodes every image and fails naming the frame whose bytes are corrupt."""
    import h5py

    path = _episode(tmp_path / "ep.hdf5", n=4)
    assert main(["episode", "info", str(path), "--verify", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verified_frames"] == {"tactile": 4, "top": 4}
    with h5py.File(path, "r+") as f:
        f["observations/images/tactile"][2] = np.arange(50, dtype=np.uint8)
    assert main(["episode", "info", str(path), "--verify"]) == 1
    assert "tactile[2]" in capsys.readouterr().err
