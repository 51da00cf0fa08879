"""The ONNX metadata schema: round trip, validation naming keys, and the torch-free header reader."""
from __future__ import annotations

import json

import numpy as np
import pytest
from onnx import TensorProto, helper

from vitac.export.metadata import build_metadata
from vitac.runtime.model_metadata import (METADATA_KEY, SCHEMA_KEY, SCHEMA_VERSION, MetadataError, ModelMetadata,
                                          UnknownSchemaError, metadata_props, parse_metadata_props,
                                          read_onnx_header)
from vitac.runtime.spaces import JOINT_NAMES


def _metadata(state_space="cartesian", size=(64, 48)) -> ModelMetadata:
    stats = {k: np.full(16, 0.5 if k.endswith("std") else 0.1) for k in
             ("state_mean", "state_std", "action_mean", "action_std")}
    pre = {c: {"crop": None, "size": list(size), "interpolation": "area"} for c in ("top", "tactile")}
    return build_metadata(policy_config={"chunk_size": 20, "fps": 15.0, "state_space": state_space},
                          train_config={"epochs": 3}, preprocessing=pre, stats=stats, precision="fp32", opset=17,
                          ir_version=8, source="ckpt", dataset_fingerprint="sha256:0", exporter="dynamo",
                          torch_version="x")


def _doc(**changes) -> dict:
    doc = json.loads(_metadata().to_json())
    for dotted, value in changes.items():
        node = doc
        *parents, last = dotted.split(".")
        for p in parents:
            node = node[p]
        if value is None:
            del node[last]
        else:
            node[last] = value
    return doc


def test_metadata_round_trips_through_metadata_props():
    """metadata_props -> parse_metadata_props gives back the same document."""
    md = _metadata("joint")
    back = parse_metadata_props(metadata_props(md))
    assert back == md
    assert back.state_names == list(JOINT_NAMES) and back.fps == 15.0 and back.chunk_size == 20


@pytest.mark.parametrize("key,value,named", [
    ("chunk_size", None, "chunk_size"),
    ("normalisation.state_mean", [0.0] * 15, "normalisation.state_mean"),
    ("cameras.tactile.preprocessing", None, "cameras.tactile.preprocessing"),
    ("export.precision", "fp8", "export.precision"),
])
def test_missing_or_invalid_key_is_named(key, value, named):
    """A missing or mistyped key raises MetadataError whose .key is the dotted path."""
    props = {SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: json.dumps(_doc(**{key: value}))}
    with pytest.raises(MetadataError) as info:
        parse_metadata_props(props, "m.onnx")
    assert info.value.key == named and "m.onnx" in str(info.value)


def test_inconsistent_documents_are_refused():
    """Names that are not the state space's, a camera size that differs from its resize, or a lost camera fail."""
    bad_names = _doc(state_names=list(JOINT_NAMES))
    bad_size = _doc(**{"cameras.top.height": 99})
    no_camera = _doc(**{"cameras.tactile": None})
    for doc, text in ((bad_names, "state_names"), (bad_size, "does not match"), (no_camera, "tactile")):
        with pytest.raises(MetadataError, match=text):
            parse_metadata_props({SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: json.dumps(doc)})


def test_a_start_frame_camera_is_twice_as_wide_as_its_resize():
    """With ``start_frame`` the graph's top input is two resized frames wide, and one wide is refused."""
    stats = {k: np.full(16, 0.5 if k.endswith("std") else 0.1) for k in
             ("state_mean", "state_std", "action_mean", "action_std")}
    pre = {"top": {"crop": None, "size": [64, 48], "interpolation": "area", "start_frame": True},
           "tactile": {"crop": None, "size": [64, 48], "interpolation": "area", "start_frame": False}}
    meta = build_metadata(policy_config={"chunk_size": 20}, train_config={}, preprocessing=pre, stats=stats,
                          precision="fp32", opset=17, ir_version=8, source="ckpt", dataset_fingerprint=None,
                          exporter="torchscript", torch_version="x")
    assert (meta.cameras["top"].width, meta.cameras["top"].height) == (128, 48)
    assert meta.cameras["tactile"].width == 64
    assert "start_frame" not in meta.cameras["tactile"].preprocessing  # one frame: written as before the key
    doc = json.loads(meta.to_json())
    doc["cameras"]["top"]["width"] = 64
    with pytest.raises(MetadataError, match="twice as wide"):
        parse_metadata_props({SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: json.dumps(doc)})


def test_additive_keys_are_accepted_within_a_schema_version():
    """An extra key from a newer exporter of the same schema is kept, not refused (the versioning rule)."""
    doc = _doc(future_key={"x": 1})
    md = parse_metadata_props({SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: json.dumps(doc)})
    assert md.model_dump()["future_key"] == {"x": 1}


def test_int8_quantization_record_round_trips_and_older_int8_files_without_it_still_load():
    """export.quantization (weight bits, targets) round-trips; an int8 document lacking it parses with None."""
    from vitac.export.quantize import quantization_info

    md = _metadata()
    q = quantization_info(8, "mixed", 24)
    int8 = md.model_copy(update={"export": md.export.model_copy(update={"precision": "int8", "quantization": q})})
    back = parse_metadata_props(metadata_props(int8))
    assert back.export.quantization.weight_bits == 8 and back.export.quantization.targets == "x86 with VNNI, Arm"
    assert json.loads(metadata_props(int8)[METADATA_KEY])["export"]["quantization"]["kind"] == "int8-qdq"
    older = _doc(**{"export.precision": "int8"})
    older["export"].pop("quantization", None)
    md_old = parse_metadata_props({SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: json.dumps(older)})
    assert md_old.export.precision == "int8" and md_old.export.quantization is None
    bad = _doc(**{"export.quantization": {"weight_bits": 9, "targets": "x"}})
    with pytest.raises(MetadataError) as info:
        parse_metadata_props({SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: json.dumps(bad)})
    assert info.value.key == "export.quantization.weight_bits"


def test_unknown_or_absent_schema_is_refused():
    """A foreign schema version or none at all raises UnknownSchemaError."""
    with pytest.raises(UnknownSchemaError, match="vitac-policy/2"):
        parse_metadata_props({SCHEMA_KEY: "vitac-policy/2", METADATA_KEY: "{}"})
    with pytest.raises(UnknownSchemaError, match="not a vitac-tracing export"):
        parse_metadata_props({})


def test_header_reader_agrees_with_onnx():
    """read_onnx_header gives the IR version, opsets and metadata_props that onnx wrote."""
    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 3])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", 3])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17), helper.make_opsetid("com.x", 1)],
                              producer_name="p", producer_version="1.0")
    model.ir_version = 8
    helper.set_model_props(model, {"a": "1", "vitac_schema": "vitac-policy/1", "unicode": "µm ✓"})
    header = read_onnx_header(model.SerializeToString())
    assert header.ir_version == 8
    assert header.opsets == {"": 17, "com.x": 1}
    assert header.metadata_props == {"a": "1", "vitac_schema": "vitac-policy/1", "unicode": "µm ✓"}
    assert header.producer == "p 1.0" and header.graph_bytes == len(graph.SerializeToString())


@pytest.mark.parametrize("data", [b"", b"hello world", b"\x08\x08", bytes(range(256))])
def test_header_reader_rejects_non_onnx_bytes(data):
    """Bytes that are not a ModelProto with an IR version and a graph raise ValueError."""
    with pytest.raises(ValueError):
        read_onnx_header(data)


@pytest.mark.parametrize("key,value,named,words", [
    ("fps", float("nan"), "fps", "finite"),
    ("fps", float("inf"), "fps", "finite"),
    ("fps", 0.0, "fps", "greater than 0"),
    ("fps", 1e9, "fps", "less than or equal to 1000"),
    ("chunk_size", 0, "chunk_size", "greater than or equal to 1"),
    ("normalisation.state_std", [0.5] * 3 + [float("nan")] + [0.5] * 12, "normalisation.state_std.3", "finite"),
    ("normalisation.action_std", [0.5] * 15 + [0.0], "normalisation.action_std", "> 0"),
    ("normalisation.action_mean", [float("-inf")] + [0.0] * 15, "normalisation.action_mean.0", "finite"),
    ("cameras.top.width", 0, "cameras.top.width", "greater than 0"),
])
def test_non_finite_or_out_of_range_values_are_refused_at_load(key, value, named, words):
    """`fps: NaN` (JSON allows the literal) and other non-finite or out-of-range values are refused
    with the key named, instead of loading a model every start then fails on."""
    raw = json.dumps(_doc(**{key: value}))  # json writes NaN / Infinity literals
    with pytest.raises(MetadataError) as info:
        parse_metadata_props({SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: raw}, "m.onnx")
    assert info.value.key == named and words in info.value.reason, info.value
