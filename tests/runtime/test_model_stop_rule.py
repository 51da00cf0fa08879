"""The stop rule a model carries: written into the ONNX file torch-free, used by the controller
unless its configuration sets the field, and recorded with where each setting came from."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from vitac.runtime.control.completion_stop import stop_rule_for_run
from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.errors import InputError
from vitac.runtime.model_metadata import MetadataError, StopRule
from vitac.runtime.model_stop_rule import _top_level_fields, write_stop_rule
from vitac.runtime.policy import ModelFileError, OnnxPolicy, load_model_metadata

BUNDLED = Path(__file__).resolve().parents[2] / "runtime" / "assets" / "sim_policy.onnx"


@pytest.fixture
def model(tmp_path) -> Path:
    path = tmp_path / "policy.onnx"
    shutil.copyfile(BUNDLED, path)
    return path


def _non_metadata_fields(data: bytes) -> list[bytes]:
    return [raw for number, _, raw, _ in _top_level_fields(data) if number != 14]


def test_the_rule_is_written_and_read_back_and_nothing_else_changes(model):
    before = model.read_bytes()
    written = write_stop_rule(model, StopRule(tactile_end_gate=0.8, calibrated_on="seen objects, 25 trials"))
    metadata, _ = load_model_metadata(model)
    assert metadata.stop_rule == written.stop_rule == StopRule(tactile_end_gate=0.8,
                                                                calibrated_on="seen objects, 25 trials")
    assert _non_metadata_fields(model.read_bytes()) == _non_metadata_fields(before)  # graph, opsets, IR: byte for byte
    original = OnnxPolicy.load(BUNDLED)
    edited = OnnxPolicy.load(model)
    assert edited.stop_rule.tactile_end_gate == 0.8 and original.stop_rule is None
    rng = np.random.default_rng(0)
    top = rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)
    tactile = rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)
    state = np.asarray(original.model_metadata.normalisation.state_mean, dtype=np.float32)
    a, b = original.predict(state, top, tactile), edited.predict(state, top, tactile)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.completion, b.completion)
    write_stop_rule(model, None)                                 # cleared
    assert load_model_metadata(model)[0].stop_rule is None


def test_out_writes_a_copy_and_a_foreign_file_is_refused_untouched(model, tmp_path):
    copy = tmp_path / "copy.onnx"
    write_stop_rule(model, StopRule(completion_threshold=0.97), out=copy)
    assert load_model_metadata(copy)[0].stop_rule.completion_threshold == 0.97
    assert load_model_metadata(model)[0].stop_rule is None
    foreign = tmp_path / "foreign.onnx"
    foreign.write_bytes(b"\x08\x07")                             # an IR version and no graph
    with pytest.raises(ModelFileError, match="not an ONNX file"):
        write_stop_rule(foreign, StopRule(tactile_end_gate=0.8))
    assert foreign.read_bytes() == b"\x08\x07"


def test_a_bad_stop_rule_in_a_file_is_a_metadata_error_naming_the_field(model, tmp_path):
    from vitac.runtime.model_metadata import METADATA_KEY, SCHEMA_KEY, SCHEMA_VERSION
    from vitac.runtime.model_stop_rule import replace_metadata_props

    metadata, _ = load_model_metadata(model)
    doc = {**metadata.model_dump(mode="json"), "stop_rule": {"tactile_end_gate": 2.0}}
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(replace_metadata_props(model.read_bytes(), {SCHEMA_KEY: SCHEMA_VERSION,
                                                                 METADATA_KEY: json.dumps(doc)}))
    with pytest.raises(MetadataError, match="stop_rule"):
        load_model_metadata(bad)


def test_the_configuration_wins_when_it_sets_a_field_and_the_model_fills_the_rest():
    rule = StopRule(completion_threshold=0.97, tactile_end_gate=0.8)
    values, origin = stop_rule_for_run(ControllerConfig(), rule)
    assert values == {"completion_threshold": 0.97, "tactile_end_gate": 0.8, "tactile_end_margin": 0.33}
    assert origin == {"completion_threshold": "model", "tactile_end_gate": "model", "tactile_end_margin": "default"}
    values, origin = stop_rule_for_run(ControllerConfig(tactile_end_gate=None, completion_threshold=0.99), rule, 0.95)
    assert values["tactile_end_gate"] is None and origin["tactile_end_gate"] == "config"   # turned off on purpose
    assert values["completion_threshold"] == 0.95 and origin["completion_threshold"] == "run"
    values, origin = stop_rule_for_run(ControllerConfig(), None)
    assert values == {"completion_threshold": 0.985, "tactile_end_gate": None, "tactile_end_margin": 0.33}
    assert set(origin.values()) == {"default"}


def test_the_cli_sets_merges_and_refuses_bad_entries(model, capsys):
    from vitac.runtime.cli.model import parse_stop_settings

    rule = parse_stop_settings(["tactile_end_gate=0.8"], None, "seen, 25 trials")
    assert parse_stop_settings([], rule, None) == rule                              # nothing asked, nothing changed
    rule = parse_stop_settings(["completion_threshold=0.97"], rule, None)          # merged, not replaced
    assert rule.settings() == {"completion_threshold": 0.97, "tactile_end_gate": 0.8}
    assert rule.calibrated_on is None          # the old note described other values
    rule = parse_stop_settings([], rule, "seen, 25 trials")
    assert rule.calibrated_on == "seen, 25 trials" and rule.settings()["completion_threshold"] == 0.97
    assert parse_stop_settings(["tactile_end_gate=null"], rule, None).settings() == {"completion_threshold": 0.97}
    with pytest.raises(InputError, match="a key among completion_threshold"):
        parse_stop_settings(["gate=0.8"], None, None)
    with pytest.raises(InputError, match="a number or null"):
        parse_stop_settings(["tactile_end_gate=high"], None, None)
    with pytest.raises(InputError, match="KEY=VALUE"):
        parse_stop_settings(["tactile_end_gate"], None, None)


def test_the_cli_reports_an_out_of_range_value_by_name_and_leaves_the_file(model):
    import subprocess
    import sys

    before = model.read_bytes()
    out = subprocess.run([sys.executable, "-m", "vitac", "model", "stop-rule", str(model),
                          "--set", "tactile_end_gate=1.5"], capture_output=True, text=True)
    assert out.returncode != 0 and "tactile_end_gate" in out.stderr and "1.5" in out.stderr, out.stderr
    assert model.read_bytes() == before
    out = subprocess.run([sys.executable, "-m", "vitac", "model", "stop-rule", str(model),
                          "--set", "tactile_end_gate=0.7"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    info = subprocess.run([sys.executable, "-m", "vitac", "model", "info", str(model)], capture_output=True, text=True)
    assert "tactile_end_gate 0.7" in info.stdout


def test_a_model_with_a_gate_stops_at_the_unseen_napkin_by_touch_and_the_episode_says_why(model, tmp_path):
    """The bundled geometric policy over-traces the 0.30 m napkin under the paper's rule
    (tests/runtime/test_free_end.py); the same file carrying the gate stops there with no
    controller setting, and a configuration that turns the gate off gets the paper's rule back."""
    from vitac.runtime.episode import Episode
    from vitac.runtime.evaluation.config import EvalConfig
    from vitac.runtime.evaluation.run import run_evaluation

    write_stop_rule(model, StopRule(tactile_end_gate=0.7))
    plan = {"objects": ("napkin",), "trials": 1, "seed": 0, "model": model}
    result = run_evaluation(EvalConfig(**plan, episodes_dir=tmp_path / "ep"), progress=False)
    assert result.to_dict()["model"]["stop_rule"]["tactile_end_gate"] == 0.7     # the table says which rule ran
    carried = result.trials[0]
    assert (carried["outcome"], carried["stop_reason"]) == ("success", "tactile_end"), carried
    with Episode.open(carried["episode"]) as ep:
        stop_rule = ep.meta.extra["stop_rule"]
    assert stop_rule["values"]["tactile_end_gate"] == 0.7 and stop_rule["origin"]["tactile_end_gate"] == "model"
    off = run_evaluation(EvalConfig(**plan, controller={"tactile_end_gate": None}), progress=False).trials[0]
    assert off["outcome"] == "over_tracing", off


def _entry(key: bytes, value: bytes, value_first: bool = False) -> bytes:
    from vitac.runtime.model_stop_rule import _length_delimited

    k, v = _length_delimited(1, key), _length_delimited(2, value)
    return _length_delimited(14, v + k if value_first else k + v)


def test_the_rewrite_keeps_foreign_entries_and_fields_and_replaces_every_vitac_entry():
    """A synthetic ModelProto: IR version, a foreign metadata entry, the vitac schema written value
    first, a graph after the metadata, and the document given twice (the last one counts)."""
    from vitac.runtime.model_metadata import read_onnx_header
    from vitac.runtime.model_stop_rule import _length_delimited, replace_metadata_props

    ir = b"\x08\x08"
    graph = _length_delimited(7, b"\x0a\x03abc")
    data = (ir + _entry(b"author", b"lab") + _entry(b"vitac_schema", b"old", value_first=True) + graph
            + _entry(b"vitac_metadata", b"{1}") + _entry(b"vitac_metadata", b"{2}"))
    out = replace_metadata_props(data, {"vitac_schema": "vitac-policy/1", "vitac_metadata": "{new}"})
    header = read_onnx_header(out)
    assert header.metadata_props == {"author": "lab", "vitac_schema": "vitac-policy/1", "vitac_metadata": "{new}"}
    assert out.startswith(ir + _entry(b"author", b"lab") + graph)          # the rest byte for byte, in order
    assert out.count(b"vitac_metadata") == 1 and out.count(b"vitac_schema") == 1
    with pytest.raises(ValueError):
        replace_metadata_props(data[:-3], {})                               # a field running past the end


def test_in_place_edits_follow_a_link_and_keep_the_file_mode(model, tmp_path):
    model.chmod(0o640)
    link = tmp_path / "current.onnx"
    link.symlink_to(model)
    write_stop_rule(link, StopRule(tactile_end_gate=0.8))
    assert link.is_symlink() and link.resolve() == model.resolve()
    assert load_model_metadata(model)[0].stop_rule.tactile_end_gate == 0.8
    assert model.stat().st_mode & 0o777 == 0o640


def test_an_unwritable_target_is_a_model_file_error_naming_it(model, tmp_path):
    target = tmp_path / "missing-dir" / "copy.onnx"
    with pytest.raises(ModelFileError, match="missing-dir.*cannot be written"):
        write_stop_rule(model, StopRule(tactile_end_gate=0.8), out=target)


def test_clear_alone_and_a_clear_of_nothing_writes_nothing(model):
    import subprocess
    import sys

    before = model.stat().st_mtime_ns
    out = subprocess.run([sys.executable, "-m", "vitac", "model", "stop-rule", str(model), "--clear"],
                         capture_output=True, text=True)
    assert out.returncode == 0 and "nothing written" in out.stdout and model.stat().st_mtime_ns == before
    out = subprocess.run([sys.executable, "-m", "vitac", "model", "stop-rule", str(model), "--clear", "--note", "x"],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "--clear" in out.stderr


def test_an_evaluation_in_the_same_process_reloads_a_rewritten_model(model):
    from vitac.runtime.evaluation.run import _onnx_policy

    first = _onnx_policy(model, 1)
    assert first.stop_rule is None and _onnx_policy(model, 1) is first     # cached while unchanged
    write_stop_rule(model, StopRule(tactile_end_gate=0.8))
    assert _onnx_policy(model, 1).stop_rule.tactile_end_gate == 0.8
