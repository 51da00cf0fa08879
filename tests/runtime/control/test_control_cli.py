"""`vitac trace` on the simulator: one episode, its outcome printed as JSON, clear refusals."""
from __future__ import annotations

import json

from vitac.cli import main
from vitac.runtime.episode import Episode


def test_trace_sim_expert_prints_one_json_outcome_and_records(tmp_path, capsys):
    """`vitac trace --sim --expert --json` exits 0 with one JSON document naming the recorded episode."""
    code = main(["trace", "--sim", "--expert", "--object", "cable", "--image-size", "64", "--seed", "1",
                 "--episodes-dir", str(tmp_path), "--json"])
    out = capsys.readouterr().out
    assert code == 0
    doc = json.loads(out)
    assert doc["state"] == "completed" and doc["outcome"]["outcome"] == "success"
    with Episode.open(doc["path"]) as ep:
        assert len(ep) == doc["steps"] + 1


def test_trace_sim_without_a_model_is_refused_with_the_flag_named(tmp_path, capsys):
    """Without --model or --expert the command exits 1 naming --model."""
    code = main(["trace", "--sim", "--episodes-dir", str(tmp_path)])
    assert code == 1 and "--model" in capsys.readouterr().err


def test_trace_sim_with_a_missing_model_file_fails_cleanly(tmp_path, capsys):
    """A model path that does not exist: exit 1, the path in the message, no traceback."""
    code = main(["trace", "--sim", "--model", str(tmp_path / "nope.onnx"), "--episodes-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 1 and "nope.onnx" in err and "Traceback" not in err


def test_controller_from_a_daemon_config_document(tmp_path):
    """build_controller_from_config: the sim backend with the expert, and clear errors for bad documents."""
    import pytest

    from vitac.runtime.control import build_controller_from_config
    from vitac.runtime.errors import ConfigError

    c = build_controller_from_config({"backend": "sim", "policy": "expert", "episodes_dir": str(tmp_path),
                                      "sim": {"object": "towel", "seed": 3, "image_size": 64, "realtime": False},
                                      "controller": {"max_duration_s": 0.5}})
    assert c.plant.object_name == "towel" and c.config.max_duration_s == 0.5
    c.close()
    with pytest.raises(ConfigError, match="backend"):
        build_controller_from_config({"backend": "ur5"})
    with pytest.raises(ConfigError, match="robot.cameras"):
        build_controller_from_config({"backend": "egm", "robot": {"ports": {"left": 0, "right": 0}}})
    with pytest.raises(ConfigError, match="max_tcp_speed_mps"):
        build_controller_from_config({"backend": "sim", "policy": "expert", "episodes_dir": str(tmp_path),
                                      "sim": {"image_size": 64, "realtime": False},
                                      "controller": {"max_tcp_speed_mps": 5.0}})
