"""`vitac bench inference` helpers: the profile parser and the --model path (no timing asserted)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from vitac.bench_cli import run_one
from vitac.export.bench import profile_by_op
from vitac.export.pipeline import ExportOptions, build_export, write_model
from vitac.runtime.bench import BenchOptions
from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
from vitac.train.configuration import preset
from vitac.train.model import ViTacACT
from vitac.train.normalisation import NormalisationStats


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    """A small random-init model exported without verification (TorchScript exporter, fast)."""
    torch.manual_seed(0)
    cfg = preset("small", {"policy.chunk_size": 10})
    stats = NormalisationStats.from_arrays([np.random.default_rng(0).normal(0.3, 0.05, (20, 16))],
                                           [np.random.default_rng(1).normal(0.3, 0.05, (20, 16))])
    extra = {"preprocessing": {c: cfg.preprocessing_for(c) for c in ("top", "tactile")}}
    art = build_export(ViTacACT(cfg.policy).eval(), cfg.policy, stats, extra,
                       ExportOptions(exporter="torchscript", verify=False, quiet=True))
    return write_model(art.model, tmp_path_factory.mktemp("bench") / "m.onnx")


def test_profile_by_op_sums_kernel_time_per_op_type(model_file, tmp_path):
    """The onnxruntime profile is read into per-op-type times that include Conv and MatMul."""
    policy = OnnxPolicy.load(model_file, OnnxPolicyConfig(providers=["cpu"], warmup_runs=0,
                                                          profile_prefix=str(tmp_path / "prof")))
    for _ in range(2):
        policy.predict(np.asarray(policy.model_metadata.normalisation.state_mean), np.zeros((96, 96, 3), np.uint8),
                       np.zeros((96, 96, 3), np.uint8))
    path = policy.end_profiling()
    by_op = profile_by_op(path, runs=2)
    assert {"Conv", "MatMul"} <= set(by_op) or {"FusedConv", "MatMul"} <= set(by_op)
    assert all(v >= 0 for v in by_op.values())
    assert list(by_op.values()) == sorted(by_op.values(), reverse=True)


def test_bench_on_a_given_model_reports_json_ready_figures(model_file):
    """`vitac bench inference --model FILE` times that file and its report serialises to JSON."""
    report = run_one("inference", BenchOptions(model=str(model_file), repeats=2))
    doc = json.loads(json.dumps(report.to_dict()))
    assert doc["bench"] == "inference" and doc["config"]["precision"] == "fp32"
    (result,) = doc["results"]
    assert result["name"] == "ort_model" and result["unit"] == "ms" and result["n"] == 2
