"""OnnxPolicy: loads an exported file torch-free, predicts, and refuses bad files and inputs clearly."""
from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from vitac.cli import main
from vitac.runtime import policy as policy_mod
from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError, InputError
from vitac.runtime.int8_cpu import EXACT_KERNELS_CONFIG_KEY, WEIGHT_BITS_TARGETS, cpu_int8
from vitac.runtime.model_metadata import METADATA_KEY, SCHEMA_KEY, MetadataError, UnknownSchemaError
from vitac.runtime.policy import (PROVIDER_NAMES, ModelFileError, OnnxPolicy, OnnxPolicyConfig,
                                  ProviderUnavailableError)

CPU = OnnxPolicyConfig(providers=["cpu"], warmup_runs=1)


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    """A small random-init policy exported (TorchScript exporter: the fast one) to an ONNX file."""
    import torch

    from vitac.export.pipeline import ExportOptions, build_export, write_model
    from vitac.train.configuration import preset
    from vitac.train.model import ViTacACT
    from vitac.train.normalisation import NormalisationStats

    torch.manual_seed(0)
    cfg = preset("small", {"policy.top_size": (64, 48), "data.preprocessing": {
        "top": {"crop": (10, 0, 120, 90), "size": (64, 48), "interpolation": "area"}}})
    rng = np.random.default_rng(0)
    states = [0.3 + 0.05 * rng.standard_normal((40, 16))]
    stats = NormalisationStats.from_arrays(states, states)
    extra = {"preprocessing": {c: cfg.preprocessing_for(c) for c in ("top", "tactile")},
             "train_config": cfg.model_dump(mode="json"), "dataset_fingerprint": "sha256:x"}
    art = build_export(ViTacACT(cfg.policy).eval(), cfg.policy, stats, extra,
                       ExportOptions(exporter="torchscript", random_batches=1, quiet=True))
    return write_model(art.model, tmp_path_factory.mktemp("policy") / "small.onnx")


@pytest.fixture(scope="module")
def policy(model_path):
    return OnnxPolicy.load(model_path, CPU)


def _rewrite(src, dst, edit):
    model = onnx.load(str(src))
    props = {p.key: p.value for p in model.metadata_props}
    edit(props)
    del model.metadata_props[:]
    for k, v in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(dst))
    return dst


def _inputs(policy, seed=0):
    rng = np.random.default_rng(seed)
    state = np.asarray(policy.model_metadata.normalisation.state_mean) + 0.01 * rng.standard_normal(16)
    return (state, rng.integers(0, 256, policy.image_shapes["top"], dtype=np.uint8),
            rng.integers(0, 256, policy.image_shapes["tactile"], dtype=np.uint8))


def test_policy_runs_and_model_info_works_without_torch(torch_free, model_path):
    """In a process where torch cannot import, the policy loads, predicts a chunk and `model info --json` works."""
    proc = torch_free(f"""
        import io, json, contextlib, numpy as np
        from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
        p = OnnxPolicy.load({str(model_path)!r}, OnnxPolicyConfig(providers=["cpu"]))
        out = p.predict(np.asarray(p.model_metadata.normalisation.state_mean), np.zeros((48, 64, 3), np.uint8),
                        np.zeros((96, 96, 3), np.uint8))
        print("SHAPES", out.actions.shape, out.completion.shape, p.providers[0])
        from vitac.cli import main
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = main(["model", "info", {str(model_path)!r}, "--json"])
        doc = json.loads(buf.getvalue())
        print("INFO", code, doc["schema"], doc["metadata"]["chunk_size"], doc["ir_version"])
        """)
    assert proc.returncode == 0, proc.stderr
    assert "SHAPES (30, 16) (30,) CPUExecutionProvider" in proc.stdout
    assert "INFO 0 vitac-policy/1 30 8" in proc.stdout


def test_policy_exposes_metadata_preprocessing_and_names(policy):
    """Element names, chunk, fps and each camera's crop/resize come from the file's metadata."""
    from vitac.runtime.spaces import CARTESIAN_NAMES

    assert policy.state_names == CARTESIAN_NAMES == policy.action_names
    assert policy.chunk_size == 30 and policy.fps == 30.0 and policy.state_space == "cartesian"
    assert policy.preprocessing["top"].crop == (10, 0, 120, 90)
    assert policy.preprocessing["top"].size == (64, 48)
    assert policy.image_shapes == {"top": (48, 64, 3), "tactile": (96, 96, 3)}
    assert policy.metadata["dataset_fingerprint"] == "sha256:x"
    assert policy.providers == ["CPUExecutionProvider"]


def test_predict_matches_the_batched_graph_and_is_float32(policy):
    """predict() returns (k, 16) and (k,) float32 equal to the batch-of-one graph output."""
    state, top, tactile = _inputs(policy)
    out = policy.predict(state, top, tactile)
    actions, completion = policy.predict_batch(state[None], top[None], tactile[None])
    assert out.actions.shape == (30, 16) and out.completion.shape == (30,)
    assert out.actions.dtype == np.float32 and out.completion.dtype == np.float32
    np.testing.assert_array_equal(out.actions, actions[0])
    assert np.all((out.completion >= 0) & (out.completion <= 1))


def test_missing_file_is_a_model_file_error(tmp_path):
    """A path that does not exist raises ModelFileError naming it."""
    with pytest.raises(ModelFileError, match="does not exist") as info:
        OnnxPolicy.load(tmp_path / "nope.onnx", CPU)
    assert info.value.path == tmp_path / "nope.onnx"


@pytest.mark.parametrize("content", [b"not a model at all\n", bytes(range(256)) * 4, b""])
def test_a_file_that_is_not_onnx_is_refused(tmp_path, content):
    """Text, binary junk and an empty file raise ModelFileError."""
    path = tmp_path / "junk.onnx"
    path.write_bytes(content)
    with pytest.raises(ModelFileError, match="not an ONNX file|empty"):
        OnnxPolicy.load(path, CPU)


def test_foreign_onnx_without_schema_is_refused(tmp_path):
    """An ONNX file that is not a vitac export raises UnknownSchemaError saying so."""
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    path = tmp_path / "foreign.onnx"
    onnx.save(helper.make_model(graph), str(path))
    with pytest.raises(UnknownSchemaError, match="not a vitac-tracing export"):
        OnnxPolicy.load(path, CPU)


def test_unknown_schema_version_is_refused(model_path, tmp_path):
    """A schema this runtime does not know raises UnknownSchemaError naming it and the known ones."""
    path = _rewrite(model_path, tmp_path / "v9.onnx", lambda p: p.update({SCHEMA_KEY: "vitac-policy/9"}))
    with pytest.raises(UnknownSchemaError, match="vitac-policy/9.*vitac-policy/1") as info:
        OnnxPolicy.load(path, CPU)
    assert info.value.schema == "vitac-policy/9"


def test_missing_metadata_key_is_named(model_path, tmp_path):
    """A metadata document without `fps` (or a camera's `height`) raises MetadataError naming the key."""
    def drop_fps(p):
        doc = json.loads(p[METADATA_KEY])
        del doc["fps"]
        p[METADATA_KEY] = json.dumps(doc)

    def drop_height(p):
        doc = json.loads(p[METADATA_KEY])
        del doc["cameras"]["top"]["height"]
        p[METADATA_KEY] = json.dumps(doc)

    with pytest.raises(MetadataError, match="'fps'") as info:
        OnnxPolicy.load(_rewrite(model_path, tmp_path / "nofps.onnx", drop_fps), CPU)
    assert info.value.key == "fps"
    with pytest.raises(MetadataError) as info:
        OnnxPolicy.load(_rewrite(model_path, tmp_path / "noheight.onnx", drop_height), CPU)
    assert info.value.key == "cameras.top.height"
    with pytest.raises(MetadataError, match="not JSON"):
        OnnxPolicy.load(_rewrite(model_path, tmp_path / "bad.onnx", lambda p: p.update({METADATA_KEY: "{"})), CPU)
    with pytest.raises(MetadataError, match="no 'vitac_metadata'"):
        OnnxPolicy.load(_rewrite(model_path, tmp_path / "none.onnx", lambda p: p.pop(METADATA_KEY)), CPU)


@pytest.mark.parametrize("field,value,match", [
    ("state", np.zeros(15), "state"),
    ("state", np.zeros((1, 16)), "state"),
    ("state", np.full(16, np.nan), "state: expected finite"),
    ("top", np.zeros((48, 64, 3), np.float32), "top: expected RGB uint8 \\(48, 64, 3\\)"),
    ("top", np.zeros((96, 96, 3), np.uint8), "top"),
    ("tactile", np.zeros((96, 96), np.uint8), "tactile"),
    ("tactile", np.zeros((1, 96, 96, 3), np.uint8), "tactile"),
])
def test_wrong_input_shape_or_dtype_is_an_input_error(policy, field, value, match):
    """Wrong shape, dtype, rank or non-finite state raises InputError naming the input and the expected form."""
    state, top, tactile = _inputs(policy)
    args = {"state": state, "top": top, "tactile": tactile, field: value}
    with pytest.raises(InputError, match=match) as info:
        policy.predict(args["state"], args["top"], args["tactile"])
    assert info.value.name == field


def _missing_provider() -> str:
    available = ort.get_available_providers()
    missing = [name for name, ep in PROVIDER_NAMES.items() if ep not in available]
    if not missing:
        pytest.skip("this onnxruntime has every provider (TensorRT, CUDA and CPU)")
    return missing[0]


def test_unavailable_provider_without_fallback_is_refused(model_path):
    """Asking for a provider this onnxruntime lacks, with fallback off, raises ProviderUnavailableError."""
    name = _missing_provider()
    with pytest.raises(ProviderUnavailableError, match=name) as info:
        OnnxPolicy.load(model_path, OnnxPolicyConfig(providers=[name, "cpu"], allow_fallback=False))
    assert "CPUExecutionProvider" in info.value.available


def test_unavailable_provider_with_fallback_runs_on_the_next_and_logs_it(model_path, caplog):
    """With fallback allowed, a missing provider is skipped, the CPU runs it, and the log says which."""
    name = _missing_provider()
    with caplog.at_level("INFO", logger="vitac.runtime.policy"):
        p = OnnxPolicy.load(model_path, OnnxPolicyConfig(providers=[name, "cpu"], allow_fallback=True))
    assert p.providers[0] == "CPUExecutionProvider"
    assert "running on CPUExecutionProvider" in caplog.text and PROVIDER_NAMES[name] in caplog.text


def test_policy_config_is_validated_with_field_names():
    """An unknown provider or a negative thread count is a ConfigError naming the field."""
    with pytest.raises(ConfigError, match="providers"):
        build_config(OnnxPolicyConfig, {"providers": ["gpu"]})
    with pytest.raises(ConfigError, match="intra_op_threads"):
        build_config(OnnxPolicyConfig, {"intra_op_threads": -1})


def test_model_info_prints_a_table(model_path, capsys):
    """`vitac model info` prints the schema, cameras, verification and every element's statistics."""
    assert main(["model", "info", str(model_path)]) == 0
    out = capsys.readouterr().out
    for text in ("vitac-policy/1", "camera top", "crop [10, 0, 120, 90]", "verify fp32", "right_qz", "chunk_size"):
        assert text in out


def test_model_info_on_a_bad_file_exits_1(tmp_path, capsys):
    """`vitac model info` on a non-ONNX file exits 1 with a one-line error, no traceback."""
    path = tmp_path / "x.onnx"
    path.write_text("hello")
    assert main(["model", "info", str(path)]) == 1
    err = capsys.readouterr().err
    assert "not an ONNX file" in err and "Traceback" not in err


def _as_int8(src, dst, weight_bits):
    """``src`` relabelled as an int8 file with ``weight_bits`` (None: an older file without the record).

    The kernel plan reads only the metadata, so the fp32 graph serves (no quantization in the test).
    """
    def edit(props):
        doc = json.loads(props[METADATA_KEY])
        doc["export"]["precision"] = "int8"
        doc["export"].pop("quantization", None)
        if weight_bits is not None:
            doc["export"]["quantization"] = {"kind": "int8-qdq", "activations": "uint8", "weights": "int8 per-channel",
                                             "weight_bits": weight_bits, "targets": WEIGHT_BITS_TARGETS[weight_bits],
                                             "ops": "mixed", "calibration_frames": 24}
        props[METADATA_KEY] = json.dumps(doc)

    return _rewrite(src, dst, edit)


_DESCRIBED_CPUS = {"x86_avx2": ("fpu avx2 fma", "x86_64"), "x86_avx512_vnni": ("avx2 avx512f avx512_vnni", "x86_64"),
                   "aarch64": ("fp asimd asimddp", "aarch64")}


@pytest.mark.parametrize("cpu, weight_bits, exact", [
    ("x86_avx2", 8, True), ("x86_avx2", 7, False), ("x86_avx2", None, True),
    ("x86_avx512_vnni", 8, False), ("x86_avx512_vnni", None, False),
    ("aarch64", 8, False), ("aarch64", 7, False), ("aarch64", None, False),
])
def test_int8_file_runs_on_exact_kernels_only_where_its_weights_saturate(model_path, tmp_path, monkeypatch, caplog,
                                                                          cpu, weight_bits, exact):
    """8-bit (or unrecorded) int8 weights on x86 without VNNI load with onnxruntime's exact kernels and a warning."""
    monkeypatch.setattr(policy_mod, "cpu_int8", lambda: cpu_int8(*_DESCRIBED_CPUS[cpu]))
    path = _as_int8(model_path, tmp_path / "int8.onnx", weight_bits)
    with caplog.at_level("WARNING", logger="vitac.runtime.policy"):
        p = OnnxPolicy.load(path, CPU)
    assert p.int8_exact_kernels is exact
    options = p._session.get_session_options()
    if exact:
        assert options.get_session_config_entry(EXACT_KERNELS_CONFIG_KEY) == "1"
        assert str(path) in caplog.text and "without VNNI" in caplog.text and "--int8-weights 7bit" in caplog.text
    else:
        with pytest.raises(RuntimeError):
            options.get_session_config_entry(EXACT_KERNELS_CONFIG_KEY)
        assert "VNNI" not in caplog.text
    assert np.all(np.isfinite(p.predict(*_inputs(p)).actions))


def test_model_info_shows_the_int8_weight_width_and_targets(model_path, tmp_path, capsys):
    """`vitac model info` (table and --json) shows an int8 file's weight bits and targets, or that they are absent."""
    for bits in (7, 8):
        path = _as_int8(model_path, tmp_path / f"int8_{bits}.onnx", bits)
        assert main(["model", "info", str(path)]) == 0
        out = capsys.readouterr().out
        assert f"int8 per-channel weights, {bits}-bit" in out and WEIGHT_BITS_TARGETS[bits] in out
        assert main(["model", "info", str(path), "--json"]) == 0
        q = json.loads(capsys.readouterr().out)["metadata"]["export"]["quantization"]
        assert q["weight_bits"] == bits and q["targets"] == WEIGHT_BITS_TARGETS[bits]
    old = _as_int8(model_path, tmp_path / "int8_old.onnx", None)
    assert main(["model", "info", str(old)]) == 0
    assert "weight width not recorded" in capsys.readouterr().out
    assert main(["model", "info", str(model_path)]) == 0
    assert "int8 targets" not in capsys.readouterr().out
