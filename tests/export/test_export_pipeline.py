"""`vitac export`: parity with PyTorch, the metadata contract, fp16/int8 variants, loud failure."""
from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from vitac.cli import main
from vitac.export import verify as verify_mod
from vitac.export.frames import episode_frames
from vitac.export.pipeline import ExportOptions, build_export, resolve_checkpoint
from vitac.export.synthetic import write_synthetic_episodes
from vitac.export.wrapper import InferenceWrapper
from vitac.runtime.errors import ConfigError, InputError
from vitac.runtime.model_metadata import METADATA_KEY, SCHEMA_KEY, SCHEMA_VERSION, parse_metadata_props
from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
from vitac.runtime.preprocessing import ImagePreprocessing
from vitac.runtime.spaces import CARTESIAN_NAMES
from vitac.train.checkpoint import load_checkpoint, save_checkpoint
from vitac.train.configuration import preset
from vitac.train.model import ViTacACT
from vitac.train.normalisation import NormalisationStats

CPU = OnnxPolicyConfig(providers=["cpu"], warmup_runs=1)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A small random-init checkpoint inside a run directory, and 3 synthetic episodes."""
    root = tmp_path_factory.mktemp("export")
    episodes = root / "episodes"
    write_synthetic_episodes(episodes, n_episodes=4, n_frames=8, seed=0)
    torch.manual_seed(0)
    cfg = preset("small")
    model = ViTacACT(cfg.policy).eval()
    rng = np.random.default_rng(0)
    states = [0.3 + 0.05 * rng.standard_normal((40, 16))]
    stats = NormalisationStats.from_arrays(states, [s + 0.001 for s in states])
    ckpt = save_checkpoint(root / "run" / "checkpoints" / "best", model, stats,
                           preprocessing={c: cfg.preprocessing_for(c) for c in ("top", "tactile")},
                           train_config=cfg.model_dump(mode="json"), dataset_fingerprint="sha256:abc")
    return {"root": root, "episodes": episodes, "run": root / "run", "checkpoint": ckpt}


@pytest.fixture(scope="module")
def exported(setup):
    """The fp32 file written by the `vitac export` command from the run directory."""
    out = setup["root"] / "model.onnx"
    code = main(["export", str(setup["run"]), "--out", str(out), "--data", str(setup["episodes"]), "--quiet"])
    assert code == 0
    return out


def _reference(checkpoint):
    model, config, stats, extra = load_checkpoint(checkpoint)
    arrays = {k: getattr(stats, k) for k in ("state_mean", "state_std", "action_mean", "action_std")}
    return InferenceWrapper(model, arrays).eval(), stats, extra


def test_export_matches_pytorch_on_episode_frames(setup, exported):
    """onnxruntime on the written file matches PyTorch to 1e-4 on normalised actions and completion."""
    wrapper, stats, extra = _reference(setup["checkpoint"])
    frames = episode_frames(setup["episodes"], extra["preprocessing"], 4, seed=3)
    state = np.stack([f[1] for f in frames])
    top, tactile = np.stack([f[2] for f in frames]), np.stack([f[3] for f in frames])
    session = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    actions, completion = session.run(["actions", "completion"], {"state": state, "top": top, "tactile": tactile})
    with torch.no_grad():
        ref_a, ref_c = wrapper(torch.from_numpy(state), torch.from_numpy(top), torch.from_numpy(tactile))
    assert actions.shape == (4, 30, 16) and completion.shape == (4, 30)
    err = np.abs((actions - ref_a.numpy()) / stats.action_std).max()
    assert err <= 1e-4
    assert np.abs(completion - ref_c.numpy()).max() <= 1e-4


def test_a_start_frame_model_exports_twice_as_wide_top_input_and_matches_pytorch(setup, tmp_path):
    """``policy.top_start_frame``: the graph's top input is ``[frame t | frame 0]`` (96 x 192), the metadata
    says so, and onnxruntime matches PyTorch on episode frames composed the way training composes them."""
    torch.manual_seed(1)
    cfg = preset("small", {"policy.top_start_frame": True})
    model = ViTacACT(cfg.policy).eval()
    rng = np.random.default_rng(0)
    states = [0.3 + 0.05 * rng.standard_normal((40, 16))]
    stats = NormalisationStats.from_arrays(states, [s + 0.001 for s in states])
    save_checkpoint(tmp_path / "run" / "checkpoints" / "best", model, stats,
                    preprocessing={c: cfg.preprocessing_for(c) for c in ("top", "tactile")},
                    train_config=cfg.model_dump(mode="json"), dataset_fingerprint="sha256:abc")
    out = tmp_path / "start.onnx"
    assert main(["export", str(tmp_path / "run"), "--out", str(out), "--data", str(setup["episodes"]), "--quiet"]) == 0
    policy = OnnxPolicy.load(out, CPU)
    assert policy.image_shapes["top"] == (96, 192, 3) and policy.image_shapes["tactile"] == (96, 96, 3)
    assert policy.preprocessing["top"].start_frame and not policy.preprocessing["tactile"].start_frame
    wrapper, _, extra = _reference(tmp_path / "run" / "checkpoints" / "best")
    frames = episode_frames(setup["episodes"], extra["preprocessing"], 3, seed=3)
    state, top, tactile = (np.stack([f[i] for f in frames]) for i in (1, 2, 3))
    assert top.shape == (3, 96, 192, 3)
    actions, completion = policy.predict_batch(state, top, tactile)
    with torch.no_grad():
        ref_a, ref_c = wrapper(torch.from_numpy(state), torch.from_numpy(top), torch.from_numpy(tactile))
    assert np.abs((actions - ref_a.numpy()) / stats.action_std).max() <= 1e-4
    assert np.abs(completion - ref_c.numpy()).max() <= 1e-4
    with pytest.raises(InputError, match="top"):
        policy.predict(state[0], top[0][:, :96], tactile[0])  # one frame without its start frame


def test_file_is_one_self_contained_opset17_ir8_graph(exported):
    """The file has opset 17, IR 8, no external data, dynamic batch, and the contract's I/O names."""
    model = onnx.load(str(exported), load_external_data=False)
    assert model.ir_version == 8
    assert {o.domain: o.version for o in model.opset_import}[""] == 17
    assert not any(t.data_location == onnx.TensorProto.EXTERNAL for t in model.graph.initializer)
    assert [i.name for i in model.graph.input] == ["state", "top", "tactile"]
    assert [o.name for o in model.graph.output] == ["actions", "completion"]
    for value in model.graph.input:
        assert value.type.tensor_type.shape.dim[0].dim_param == "batch"
    types = {i.name: i.type.tensor_type.elem_type for i in model.graph.input}
    assert types == {"state": onnx.TensorProto.FLOAT, "top": onnx.TensorProto.UINT8, "tactile": onnx.TensorProto.UINT8}


def test_metadata_round_trips_checkpoint_facts(setup, exported):
    """The metadata carries the checkpoint's fps, chunk, names, preprocessing, stats and fingerprint."""
    _, stats, extra = _reference(setup["checkpoint"])
    model = onnx.load(str(exported), load_external_data=False)
    props = {p.key: p.value for p in model.metadata_props}
    assert props[SCHEMA_KEY] == SCHEMA_VERSION
    md = parse_metadata_props(props)
    assert md.fps == 30.0 and md.chunk_size == 30 and md.state_space == "cartesian"
    assert md.state_names == list(CARTESIAN_NAMES) == md.action_names
    for cam in ("top", "tactile"):
        # the same settings; a one-frame model's file leaves out ``start_frame: false`` (older runtimes read it)
        written = ImagePreprocessing.model_validate(md.cameras[cam].preprocessing)
        assert written == ImagePreprocessing.model_validate(extra["preprocessing"][cam])
        assert "start_frame" not in md.cameras[cam].preprocessing
        assert (md.cameras[cam].width, md.cameras[cam].height) == (96, 96)
    np.testing.assert_allclose(md.normalisation.action_std, stats.action_std, rtol=1e-6)
    np.testing.assert_allclose(md.normalisation.state_mean, stats.state_mean, rtol=1e-6)
    assert md.dataset_fingerprint == "sha256:abc"
    assert md.policy_config["d_model"] == 192 and md.train_config["name"] == "small"
    assert md.export.precision == "fp32" and md.export.verification["fp32"]["ok"] is True
    assert md.export.verification["fp32"]["episodes"]["n"] > 0
    assert md.code_version.vitac
    assert json.loads(props[METADATA_KEY])["export"]["source"].endswith("best")


def test_dynamic_batch_gives_per_sample_results(exported):
    """A batch of 3 gives the same chunks as three batch-1 runs."""
    rng = np.random.default_rng(1)
    session = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    feed = {"state": rng.normal(0.3, 0.05, (3, 16)).astype(np.float32),
            "top": rng.integers(0, 256, (3, 96, 96, 3), dtype=np.uint8),
            "tactile": rng.integers(0, 256, (3, 96, 96, 3), dtype=np.uint8)}
    batched = session.run(["actions"], feed)[0]
    for i in range(3):
        single = session.run(["actions"], {k: v[i:i + 1] for k, v in feed.items()})[0]
        np.testing.assert_allclose(single[0], batched[i], atol=1e-5)


def test_run_directory_resolves_to_best_checkpoint(setup, tmp_path):
    """A run directory means its checkpoints/best; anything else is a ConfigError naming the path."""
    assert resolve_checkpoint(setup["run"]) == setup["checkpoint"]
    assert resolve_checkpoint(setup["checkpoint"]) == setup["checkpoint"]
    with pytest.raises(ConfigError, match=str(tmp_path)):
        resolve_checkpoint(tmp_path)


def test_verification_failure_exits_nonzero_and_writes_nothing(setup, monkeypatch, capsys):
    """Past the tolerance, `vitac export` prints the error table, exits 1 and leaves no file."""
    monkeypatch.setitem(verify_mod.TOLERANCES, "fp32", verify_mod.Tolerance(actions_max_abs=1e-12))
    out = setup["root"] / "rejected.onnx"
    code = main(["export", str(setup["checkpoint"]), "--out", str(out), "--exporter", "torchscript", "--quiet"])
    assert code == 1
    err = capsys.readouterr().err
    assert "past the tolerance" in err and "max_abs<=1e-12" in err and "NO" in err
    assert not out.exists() and not list(out.parent.glob(".rejected.onnx.tmp-*"))


def test_verify_reports_errors_of_a_perturbed_graph():
    """verify_session measures the error it is shown and raises VerificationError past the bound."""
    stats = {"state_mean": np.zeros(16), "state_std": np.ones(16), "action_mean": np.zeros(16),
             "action_std": np.full(16, 2.0)}
    sample = verify_mod.Sample("random", np.zeros((2, 16), np.float32), np.zeros((2, 8, 8, 3), np.uint8),
                               np.zeros((2, 8, 8, 3), np.uint8))
    ref = lambda s, t, c: (np.ones((2, 5, 16)), np.full((2, 5), 0.5))  # noqa: E731
    off = lambda s, t, c: (np.ones((2, 5, 16)) + 2e-3, np.full((2, 5), 0.5))  # noqa: E731
    with pytest.raises(verify_mod.VerificationError) as info:
        verify_mod.verify_session("fp32", off, ref, [sample], stats)
    row = info.value.report.rows[0]
    assert row.max_abs == pytest.approx(1e-3) and not row.ok  # 2e-3 raw / std 2
    assert verify_mod.verify_session("fp32", ref, ref, [sample], stats).ok


def test_fp16_variant_keeps_normalisation_float32_and_stays_within_bounds(setup, exported):
    """The fp16 file has float32 I/O, fp16 weights, float32 normalisation/LayerNorm, and passes its bounds."""
    model, config, stats, extra = load_checkpoint(setup["checkpoint"])
    art = build_export(model, config, stats, extra, ExportOptions(precision="fp16", data_dir=setup["episodes"],
                                                                  verify_frames=4, random_batches=1, quiet=True),
                       traced=onnx.load(str(exported)))
    assert art.reports["fp16"].ok and art.metadata.export.precision == "fp16"
    inits = {i.name: i.data_type for i in art.model.graph.initializer}
    assert inits["top_input.scale"] == onnx.TensorProto.FLOAT
    assert inits["action_output.std"] == onnx.TensorProto.FLOAT
    assert sum(t == onnx.TensorProto.FLOAT16 for t in inits.values()) > 0.5 * len(inits)
    assert len(art.kept_float32["LayerNormalization"]) == 8 and art.kept_float32["positional"]
    types = {o.name: o.type.tensor_type.elem_type for o in art.model.graph.output}
    assert types == {"actions": onnx.TensorProto.FLOAT, "completion": onnx.TensorProto.FLOAT}
    path = setup["root"] / "fp16.onnx"
    path.write_bytes(art.model.SerializeToString())
    out = OnnxPolicy.load(path, CPU).predict(np.asarray(stats.state_mean), np.zeros((96, 96, 3), np.uint8),
                                             np.zeros((96, 96, 3), np.uint8))
    assert out.actions.dtype == np.float32 and np.all(np.isfinite(out.actions))


def _int8_weights(model):
    """The int8 initializers of a QDQ graph (the quantized weights and their zero points)."""
    return [onnx.numpy_helper.to_array(i) for i in model.graph.initializer if i.data_type == onnx.TensorProto.INT8]


@pytest.fixture(scope="module")
def int8_default(setup, exported):
    """The int8 export with the default options (7-bit weights), verified on held-out frames."""
    model, config, stats, extra = load_checkpoint(setup["checkpoint"])
    return build_export(model, config, stats, extra,
                        ExportOptions(precision="int8", data_dir=setup["episodes"], verify_frames=8,
                                      calibration_frames=24, random_batches=1, quiet=True),
                        traced=onnx.load(str(exported)))


def test_int8_variant_is_quantized_and_within_bounds_on_held_out_frames(setup, int8_default):
    """The int8 file is QDQ-quantized, keeps LayerNorm/Softmax float and meets the held-out error bounds."""
    art = int8_default
    report = art.reports["int8"]
    assert report.ok
    rows = {(r.source, r.output): r for r in report.rows}
    assert rows[("episodes", "actions(norm)")].mean_abs <= 0.02
    assert rows[("episodes", "completion")].mean_abs <= 0.02
    ops = {n.op_type for n in art.model.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear", "LayerNormalization", "Softmax"} <= ops
    path = setup["root"] / "int8.onnx"
    path.write_bytes(art.model.SerializeToString())
    policy = OnnxPolicy.load(path, CPU)
    assert policy.model_metadata.export.precision == "int8"
    assert not policy.int8_exact_kernels  # 7-bit weights: the fast kernels are exact on any CPU


def test_default_int8_weights_are_7bit_so_no_cpu_saturates_them(int8_default):
    """Every int8 weight of the default export lies in [-64, 64] (u8 x s8 pair sums <= 32640), recorded as 7-bit."""
    art = int8_default
    weights = _int8_weights(art.model)
    assert len(weights) > 50
    assert max(int(np.abs(w.astype(np.int16)).max()) for w in weights) == 64
    q = art.metadata.export.quantization
    assert (q.kind, q.activations, q.weights, q.weight_bits) == ("int8-qdq", "uint8", "int8 per-channel", 7)
    assert q.targets == "any (x86 with or without VNNI, Arm)" and q.ops == "mixed" and q.calibration_frames > 0
    props = {p.key: p.value for p in art.model.metadata_props}
    assert json.loads(props[METADATA_KEY])["export"]["quantization"]["weight_bits"] == 7


def test_8bit_int8_weights_use_the_full_range_and_meet_the_bound_with_exact_products(setup, exported):
    """Opt-in 8-bit weights reach +-127, are recorded for VNNI/Arm, and with exact int8 products meet the bound."""
    from vitac.export.frames import episode_samples, split_frames
    from vitac.export.pipeline import ort_runner
    from vitac.export.quantize import quantize_int8

    _, _, stats, extra = load_checkpoint(setup["checkpoint"])
    frames = episode_frames(setup["episodes"], extra["preprocessing"], 32, seed=0)
    calibration, held_out = split_frames(frames)
    fp32 = onnx.load(str(exported))
    res = quantize_int8(fp32, calibration, weight_bits=8)
    assert max(int(np.abs(w.astype(np.int16)).max()) for w in _int8_weights(res.model)) == 127
    assert (res.quantization.weight_bits, res.quantization.targets) == (8, "x86 with VNNI, Arm")
    arrays = {k: np.asarray(getattr(stats, k)) for k in ("state_mean", "state_std", "action_mean", "action_std")}
    report = verify_mod.verify_session("int8", ort_runner(res.model.SerializeToString(), exact_int8=True),
                                       ort_runner(fp32.SerializeToString()), episode_samples(held_out), arrays,
                                       raise_on_failure=False)
    assert report.ok, report.table()


def test_int8_without_episode_frames_is_refused(setup):
    """int8 needs calibration frames: without --data it is a ConfigError naming `data`."""
    model, config, stats, extra = load_checkpoint(setup["checkpoint"])
    with pytest.raises(ConfigError, match="data"):
        build_export(model, config, stats, extra, ExportOptions(precision="int8", quiet=True))


def test_export_options_are_validated():
    """An unknown precision/exporter or a negative frame count is a ConfigError naming the field."""
    for kwargs, field in (({"precision": "fp8"}, "precision"), ({"exporter": "jit"}, "exporter"),
                          ({"verify_frames": -1}, "verify_frames"), ({"int8_weight_bits": 6}, "int8_weight_bits"),
                          ({"precision": "int8", "calibration_frames": 0}, "calibration_frames")):
        with pytest.raises(ConfigError) as info:
            ExportOptions(**kwargs)
        assert info.value.field == field


@pytest.mark.parametrize("argv, bits", [([], 7), (["--int8-weights", "8bit"], 8), (["--int8-weights", "7bit"], 7),
                                        (["--reduce-range"], 7)])
def test_export_command_passes_the_int8_weight_width(tmp_path, monkeypatch, argv, bits):
    """`vitac export --int8` defaults to 7-bit weights; `--int8-weights 8bit` opts in; `--reduce-range` means 7-bit."""
    from types import SimpleNamespace

    from vitac.export import pipeline

    seen = {}

    def fake_export(checkpoint, out, options):
        seen["options"] = options
        out.write_bytes(b"x")
        return SimpleNamespace(reports={}, kept_float32=None,
                               metadata=SimpleNamespace(export=SimpleNamespace(quantization=None)))

    monkeypatch.setattr(pipeline, "export_checkpoint", fake_export)
    out = tmp_path / "m.onnx"
    assert main(["export", str(tmp_path), "--out", str(out), "--int8", "--quiet", *argv]) == 0
    assert seen["options"].precision == "int8" and seen["options"].int8_weight_bits == bits


def test_written_model_is_readable_by_others_under_the_umask(tmp_path):
    """mkstemp makes 0600 files; the model a daemon user must read gets 0666 & ~umask instead."""
    import os

    import onnx
    from onnx import TensorProto, helper

    from vitac.export.pipeline import write_model

    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    old = os.umask(0o022)
    try:
        path = write_model(helper.make_model(graph), tmp_path / "m.onnx")
    finally:
        os.umask(old)
    assert (path.stat().st_mode & 0o777) == 0o644
    assert onnx.load(str(path)).graph.node[0].op_type == "Identity"
    assert not list(tmp_path.glob(".m.onnx.tmp-*"))
