"""`vitac eval --resume`: an interrupted or shorter evaluation is extended, never rerun or cut."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from vitac.cli import main
from vitac.runtime.errors import InputError
from vitac.runtime.evaluation import run as eval_run
from vitac.runtime.evaluation.resume import model_sha256, reusable_trials

IMAGE = 64
BASE = ["eval", "--policy", "expert", "--objects", "cable,towel", "--seed", "5", "--image-size", str(IMAGE),
        "--max-duration", "8", "--no-progress"]


@pytest.fixture()
def counted(monkeypatch):
    """Count the trials actually run (in this process: one worker)."""
    ran: list[tuple[str, int]] = []
    real = eval_run._trial_job

    def job(j):
        ran.append((j[0], j[1]))
        return real(j)

    monkeypatch.setattr(eval_run, "_trial_job", job)
    return ran


def _key(trial: dict) -> tuple:
    return trial["object"], trial["index"], trial["seed"], trial["outcome"], round(trial["completion_ratio"], 9)


def test_resume_runs_only_the_missing_trials_and_equals_a_fresh_run(tmp_path, counted):
    """--trials 1 then --trials 2 --resume runs one more trial per object; the document equals a fresh --trials 2."""
    out, fresh = tmp_path / "eval.json", tmp_path / "fresh.json"
    assert main([*BASE, "--trials", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["complete"] is True
    counted.clear()
    assert main([*BASE, "--trials", "2", "--out", str(out), "--resume"]) == 0
    assert counted == [("cable", 1), ("towel", 1)]
    assert main([*BASE, "--trials", "2", "--out", str(fresh)]) == 0
    resumed, again = json.loads(out.read_text()), json.loads(fresh.read_text())
    assert [_key(t) for t in resumed["trials"]] == [_key(t) for t in again["trials"]]
    assert [t["index"] for t in resumed["trials"]] == [0, 1, 0, 1]  # plan order, not run order
    assert resumed["overall"]["counts"] == again["overall"]["counts"] and resumed["complete"] is True
    counted.clear()
    assert main([*BASE, "--trials", "2", "--out", str(out), "--resume"]) == 0  # nothing left to run
    assert counted == []


def test_a_parallel_resume_equals_a_serial_run(tmp_path):
    """--resume with two worker processes runs the missing trials there and gives the serial run's document."""
    out, serial = tmp_path / "eval.json", tmp_path / "serial.json"
    assert main([*BASE, "--trials", "1", "--out", str(out)]) == 0
    assert main([*BASE, "--trials", "2", "--out", str(out), "--resume", "--workers", "2"]) == 0
    assert main([*BASE, "--trials", "2", "--out", str(serial)]) == 0
    a, b = json.loads(out.read_text()), json.loads(serial.read_text())
    assert [_key(t) for t in a["trials"]] == [_key(t) for t in b["trials"]] and a["complete"] is True


def test_an_interrupted_run_keeps_its_trials_and_resumes(tmp_path, monkeypatch):
    """Each finished trial is checkpointed to --out ("complete": false); --resume runs the rest."""
    out = tmp_path / "eval.json"
    real, ran = eval_run._trial_job, []

    def failing(j):
        if len(ran) == 2:
            raise KeyboardInterrupt  # the operator's Ctrl-C, mid-evaluation
        ran.append(j[:2])
        return real(j)

    monkeypatch.setattr(eval_run, "_trial_job", failing)
    assert main([*BASE, "--trials", "2", "--out", str(out)]) == 130  # the CLI's exit status on Ctrl-C
    partial = json.loads(out.read_text())
    assert partial["complete"] is False and [(t["object"], t["index"]) for t in partial["trials"]] == ran
    ran.clear()
    monkeypatch.setattr(eval_run, "_trial_job", lambda j: (ran.append(j[:2]), real(j))[1])
    assert main([*BASE, "--trials", "2", "--out", str(out), "--resume"]) == 0
    assert ran == [("towel", 0), ("towel", 1)]
    done = json.loads(out.read_text())
    assert done["complete"] is True and done["overall"]["n"] == 4


def test_resume_refuses_other_settings_and_a_document_it_would_cut(tmp_path, capsys):
    """Another trial-shaping setting, or stored trials outside the plan, exit 1 naming the field; the file stays."""
    out = tmp_path / "eval.json"
    assert main([*BASE, "--trials", "2", "--objects", "cable", "--out", str(out)]) == 0
    before = out.read_text()
    capsys.readouterr()
    assert main([*BASE, "--trials", "2", "--objects", "cable", "--out", str(out), "--resume",
                 "--max-duration", "9"]) == 1
    assert "config.max_duration_s" in capsys.readouterr().err
    assert main([*BASE, "--trials", "1", "--objects", "cable", "--out", str(out), "--resume"]) == 1
    err = capsys.readouterr().err
    assert "1 trial(s) outside it: cable #1" in err and "extended, never cut" in err
    assert main([*BASE, "--trials", "2", "--objects", "cable", "--resume"]) == 1
    assert "--out FILE" in capsys.readouterr().err
    assert main([*BASE, "--trials", "1", "--objects", "cable", "--out", str(out)]) == 1  # neither flag
    assert "--overwrite to replace it" in capsys.readouterr().err
    doc = json.loads(before)
    doc["environment"]["mujoco"] = "0.0"  # a document from another MuJoCo: its physics is not this one's
    out.write_text(json.dumps({**doc, "config": {**doc["config"], "sim": {"engine": "mujoco"}}}))
    assert main([*BASE, "--trials", "2", "--objects", "cable", "--out", str(out), "--resume", "--engine", "mujoco"]) == 1
    assert "environment.mujoco" in capsys.readouterr().err
    out.write_text(before)
    assert main([*BASE, "--trials", "1", "--objects", "cable", "--out", str(out), "--overwrite"]) == 0
    assert json.loads(out.read_text())["overall"]["n"] == 1


def test_the_model_is_matched_by_its_fingerprint(tmp_path, caplog):
    """A stored sha256 must equal the model's; an old document without one is matched by path, with a warning."""
    model, other = tmp_path / "m.onnx", tmp_path / "other.onnx"
    model.write_bytes(b"weights A")
    other.write_bytes(b"weights B")
    config = {"seed": 0, "policy": "onnx", "image_size": 96, "inference_latency_s": 0.03, "max_duration_s": None,
              "controller": {}, "sim": {}}
    plan = [("cable", 0, 11)]
    trial = {"object": "cable", "index": 0, "seed": 11, "outcome": "success"}
    doc = tmp_path / "eval.json"

    def write(model_doc):
        doc.write_text(json.dumps({"trials": [trial], "config": {**config, "trials": 5}, "model": model_doc}))

    write({"path": str(model), "sha256": model_sha256(model)})
    assert reusable_trials(doc, config, model, plan) == [trial]
    with pytest.raises(InputError, match="model.sha256"):
        reusable_trials(doc, config, other, plan)
    write({"path": str(model)})
    with caplog.at_level(logging.WARNING):
        assert reusable_trials(doc, config, model, plan) == [trial]
    assert "matched by path only" in caplog.text
    with pytest.raises(InputError, match="model.path"):
        reusable_trials(doc, config, other, plan)
    with pytest.raises(InputError, match="cannot be fingerprinted"):
        reusable_trials(doc, config, Path("ws://localhost:8765"), plan)  # a policy server
    assert reusable_trials(tmp_path / "absent.json", config, model, plan) == []
    doc.write_text("{not json")
    with pytest.raises(InputError, match="readable"):
        reusable_trials(doc, config, model, plan)
