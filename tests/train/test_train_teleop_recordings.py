"""Issue 13 end to end: the simulated operator records 5 episodes per seen object through ``vitac record --sim``,
and ``vitac train --config small`` accepts them (teleoperation files are demonstrations like any other)."""
from __future__ import annotations

import json

from vitac.cli import main
from vitac.runtime.episode import Episode

from test_train_cli import TINY

SEEN = ("shoelace", "cable", "towel", "cloth")


def test_recorded_teleoperation_episodes_train(tmp_path, capsys):
    data = tmp_path / "demos"
    for obj in SEEN:
        rc = main(["record", "--sim", "--object", obj, "--episodes", "5", "--out", str(data / obj), "--image-size",
                   "64", "--max-duration", "2", "--seed", str(len(obj)), "--json"])
        doc = json.loads(capsys.readouterr().out)
        assert rc == 0 and len(doc["saved"]) == 5, doc
    files = sorted(data.rglob("*.hdf5"))
    assert len(files) == 20
    with Episode.open(files[0]) as ep:
        assert ep.meta.extra["source"] == "teleoperation" and ep.labels is not None
        assert ep.action_joint is not None and "haptic_intensity" in ep.predictions
    flat = tmp_path / "all"
    flat.mkdir()
    for f in files:
        (flat / f"{f.parent.name}-{f.name}").symlink_to(f)
    args = ["train", "--data", str(flat), "--out", str(tmp_path / "run"), "--no-progress", "--config", "small",
            "--epochs", "1"]
    for item in TINY:
        args += ["--set", item]
    assert main(args) == 0
    assert "trained 1 epochs" in capsys.readouterr().out
