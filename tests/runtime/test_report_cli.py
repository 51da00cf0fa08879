"""`vitac report DIR`: the outcome table from labelled episode files; unlabelled and unreadable ones excluded."""
from __future__ import annotations

import json

import numpy as np
import pytest

from vitac.cli import main
from vitac.runtime.episode import EpisodeMeta, EpisodeWriter
from vitac.runtime.errors import EpisodeError
from vitac.runtime.evaluation.outcome import wilson_interval
from vitac.runtime.evaluation.outcome_label import write_outcome_label
from vitac.runtime.evaluation.report import report_document


def _episode(path, obj, frames=6, outcome=None, sim=False):
    """A tiny complete episode file (16 px images) with an optional recorded outcome."""
    rng = np.random.default_rng(len(path.name))
    meta = EpisodeMeta(sim=sim, object=obj, object_kind="1d")
    with EpisodeWriter(path, meta, top="png", tactile="png") as w:
        for _ in range(frames):
            img = rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)
            pose = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, -0.05, 0.2, 1, 0, 0, 0], float)
            w.append(top=img, tactile=img, ee_pose=pose, joint_positions=np.zeros(14), gripper=np.zeros(2),
                     qpos=np.r_[pose, 0, 0], action=np.r_[pose, 0, 0])
        if outcome is not None:
            w.set_outcome(outcome)
    return path


@pytest.fixture
def lab(tmp_path):
    """A directory like a lab's: robot runs labelled by a person, one unlabelled, one sim run, one broken file."""
    robot = {"outcome": None, "labelled": False, "stop_reason": "completion", "duration_s": 12.0}
    for i, (obj, verdict, ratio) in enumerate([("shoelace", "success", 0.97), ("shoelace", "object_dropping", 0.4),
                                               ("shoelace", "success", None), ("towel", "early_stopping", 0.7)]):
        p = _episode(tmp_path / f"run_{i}.hdf5", obj, outcome={**robot, "duration_s": 10.0 + i})
        write_outcome_label(p, {"outcome": verdict, "completion_ratio": ratio, "labelled_by": "tester"})
    _episode(tmp_path / "run_4.hdf5", "towel", outcome=robot)                       # nobody labelled it
    _episode(tmp_path / "sim_0.hdf5", "cable", sim=True,
             outcome={"outcome": "over_tracing", "labelled": True, "completion_ratio": 1.0, "duration_s": 8.0,
                      "source": "sim ground truth"})
    (tmp_path / "broken.hdf5").write_bytes(b"not hdf5")
    return tmp_path


def test_labelled_runs_are_tabulated_and_the_rest_listed(lab):
    """Person labels and measured sim outcomes count; unlabelled and unreadable files are listed and excluded."""
    doc = report_document(lab)
    assert doc["sources"] == {"label": 4, "recorded": 1, "unlabelled": 1, "unreadable": 1}
    assert doc["unlabelled"] == [str(lab / "run_4.hdf5")]
    assert doc["unreadable"][0]["path"] == str(lab / "broken.hdf5")
    shoelace = doc["objects"]["shoelace"]
    assert shoelace["n"] == 3 and shoelace["counts"]["success"] == 2 and shoelace["counts"]["object_dropping"] == 1
    assert shoelace["success_rate"] == pytest.approx(2 / 3)
    assert shoelace["success_interval"] == pytest.approx(list(wilson_interval(2, 3)))
    assert shoelace["success_time_mean_s"] == pytest.approx((10.0 + 12.0) / 2)  # the recorded durations
    # the label without a ratio is left out of the completion mean, not counted as 0
    assert shoelace["completion_ratio_n"] == 2 and shoelace["completion_ratio_mean"] == pytest.approx((0.97 + 0.4) / 2)
    assert doc["objects"]["cable"]["counts"]["over_tracing"] == 1
    assert doc["overall"]["n"] == 5 and doc["overall"]["object_dropping_rate"] == pytest.approx(1 / 5)


def test_labels_only_ignores_measured_outcomes(lab):
    """--labels-only counts only a person's labels: the sim run becomes unlabelled."""
    doc = report_document(lab, labels_only=True)
    assert doc["sources"]["recorded"] == 0 and doc["overall"]["n"] == 4
    assert str(lab / "sim_0.hdf5") in doc["unlabelled"]


def test_report_cli_prints_the_table_and_json(lab, capsys):
    """`vitac report DIR` prints the paper's table and the exclusions; --json one document."""
    assert main(["report", str(lab)]) == 0
    text = capsys.readouterr().out
    assert "5 labelled trials" in text and "1 unlabelled" in text and "success (Wilson 95%)" in text
    assert "unlabelled: " + str(lab / "run_4.hdf5") in text and "unreadable: " in text
    assert main(["report", str(lab), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["overall"]["n"] == 5 and [t["source"] for t in doc["trials"]].count("label") == 4


def test_report_without_labels_exits_1_with_advice(tmp_path, capsys):
    """A directory with no labelled run exits 1 and says how to label."""
    _episode(tmp_path / "run.hdf5", "cable", outcome={"outcome": None, "labelled": False})
    assert main(["report", str(tmp_path)]) == 1
    assert "PUT /v1/episodes/{id}/outcome" in capsys.readouterr().err


def test_report_on_a_missing_directory_is_an_episode_error(tmp_path):
    """A path that is not a directory raises EpisodeError naming it."""
    with pytest.raises(EpisodeError, match="not a directory"):
        report_document(tmp_path / "nope")


def test_report_pools_seen_and_unseen_runs(lab):
    """With an unseen preset beside the seen ones the report has seen/unseen rows, completion over known ratios."""
    p = _episode(lab / "run_5.hdf5", "napkin", outcome={"outcome": None, "labelled": False, "duration_s": 9.0})
    write_outcome_label(p, {"outcome": "success", "completion_ratio": 0.98, "labelled_by": "tester"})
    doc = report_document(lab)
    seen, unseen = doc["groups"]["seen"], doc["groups"]["unseen"]
    assert seen["n"] == 5 and seen["counts"]["success"] == 2 and unseen["n"] == 1
    assert unseen["completion_ratio_mean"] == pytest.approx(0.98) and unseen["completion_ratio_n"] == 1
    assert seen["completion_ratio_n"] == 4   # shoelace 0.97, 0.4; towel 0.7; cable 1.0 (one label has none)
    assert report_document(lab.parent / lab.name, labels_only=True)["groups"]["unseen"]["n"] == 1
