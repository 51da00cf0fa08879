"""``vitac bench inference [--config small|paper] [--json]``: onnxruntime vs PyTorch eager, one run.

What is measured, on the same inputs (a preprocessed frame from an episode file), batch 1,
on the CPU, after warm-up:

- ``torch_eager``: the exported wrapper (raw units in and out) in PyTorch eager, no_grad;
- ``ort_fp32``: :class:`~vitac.runtime.policy.OnnxPolicy` ``predict`` with the default
  config (CPU provider, all graph optimisations, one intra-op thread per core) — what the
  robot runs, input checks included;
- one figure per onnxruntime setting tried (threads, optimisation level, spinning), and the
  per-op-type time from onnxruntime's profiler;
- ``ort_int8``: the static QDQ variant calibrated on episode frames as ``vitac export --int8``
  writes it (7-bit weights, ``mixed`` ops), with its error on held-out frames; ``ort_int8_8bit``
  the same with 8-bit weights (``--int8-weights 8bit``), whose error is that of its targets
  (exact products); on x86 without VNNI it is timed on onnxruntime's exact u8 x u8 kernels, as
  the runtime runs it there, and the error of this CPU's saturating fast path is reported too
  (``int8_8bit_fast_path_*``); the config names the CPU (``cpu_int8``: with or without VNNI);
- the error between PyTorch and onnxruntime (normalised actions, completion), the model's
  FLOPs (``torch.utils.flop_counter``) and this machine's fp32 GEMM rate, from which the
  compute ceiling ``FLOPs / GEMM rate`` follows;
- ratios (unit ``x``): PyTorch / ORT (all cores, and one thread each: on a contended
  machine PyTorch's OpenMP pool degrades far more than onnxruntime's, so the one-thread
  ratio is the fairer one there), ORT / ceiling, fp32 / int8.

The weights are random (a fresh model of the chosen preset, seed 0) and the episodes are
synthetic (:mod:`vitac.export.synthetic`): speed does not depend on the weights' values;
the int8 error of a trained model should be re-measured with ``vitac export --int8 --data``.
With ``--model FILE`` only that ONNX file is timed (random inputs, no PyTorch).
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise, time_calls
from vitac.runtime.int8_cpu import SATURATION_FREE_WEIGHT_BITS, cpu_int8

__all__ = ["ISSUE_BASELINES_MS", "run", "model_flops", "gemm_gflops", "profile_by_op"]

#: Issue 5's figures for the paper-size model (its machine: 2 cores, AVX2 without VNNI).
ISSUE_BASELINES_MS = {"pytorch_eager_paper": 907.0, "lerobot_act_1_decoder_layer_paper": 759.0,
                      "lerobot_act_7_decoder_layers_paper": 888.0, "plain_onnxruntime_export_paper": 715.0,
                      "fp32_compute_ceiling_paper": 670.0}


def _log(text: str) -> None:
    print(f"[bench inference] {text}", file=sys.stderr, flush=True)


def model_flops(wrapper: Any, inputs: tuple) -> dict[str, float]:
    """FLOPs of one inference (``torch.utils.flop_counter``): total, convolutions, the rest [GFLOP]."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:  # not under no_grad: its module hooks need autograd
        wrapper(*inputs)
    per_op = {str(k): v for k, v in counter.get_flop_counts().get("Global", {}).items()}
    total = sum(per_op.values())
    conv = sum(v for k, v in per_op.items() if "convolution" in k)
    return {"total": total / 1e9, "conv": conv / 1e9, "linear_attention": (total - conv) / 1e9}


def gemm_gflops(n: int = 2048, repeats: int = 5) -> dict[str, float]:
    """This machine's fp32 GEMM rate [GFLOP/s], best of ``repeats``, by library (all cores).

    ``onnxruntime`` (an ``n x n`` MatMul graph: the kernels the model runs on) and ``torch``
    (``torch.mm``, oneDNN/MKL); the ceiling uses the faster of the two.
    """
    import onnxruntime as ort
    import torch
    from onnx import TensorProto, helper

    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    spec = [helper.make_tensor_value_info(k, TensorProto.FLOAT, [n, n]) for k in ("a", "b", "c")]
    graph = helper.make_graph([helper.make_node("MatMul", ["a", "b"], ["c"])], "gemm", spec[:2], spec[2:])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    flop = 2 * n ** 3
    return {"onnxruntime": flop / (min(time_calls(lambda: session.run(None, {"a": a, "b": b}), repeats, 2)) / 1e3) / 1e9,
            "torch": flop / (min(time_calls(lambda: torch.mm(ta, tb), repeats, 2)) / 1e3) / 1e9}


def profile_by_op(profile_file: str, runs: int) -> dict[str, float]:
    """Mean time per inference by op type [ms] from an onnxruntime profile JSON."""
    events = json.loads(Path(profile_file).read_text())
    out: dict[str, float] = defaultdict(float)
    for e in events:
        if e.get("cat") == "Node" and e.get("name", "").endswith("_kernel_time"):
            out[e.get("args", {}).get("op_name", "?")] += e.get("dur", 0) / 1e3 / runs
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _time_policy(policy: Any, frame: tuple, n: int) -> list[float]:
    _, state, top, tactile = frame
    return time_calls(lambda: policy.predict(state, top, tactile), n, warmup=2)


def _model_only(options: BenchOptions) -> BenchReport:
    from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig

    policy = OnnxPolicy.load(options.model, OnnxPolicyConfig(providers=["cpu"]))
    rng = np.random.default_rng(0)
    state = np.asarray(policy.model_metadata.normalisation.state_mean, np.float32)
    imgs = {c: rng.integers(0, 256, policy.image_shapes[c], dtype=np.uint8) for c in ("top", "tactile")}
    times = _time_policy(policy, ("", state, imgs["top"], imgs["tactile"]), options.n(30, 5))
    report = BenchReport("inference", config={"model": str(options.model), "precision":
                                              policy.model_metadata.export.precision, "providers": policy.providers})
    report.results.append(summarise("ort_model", times, "ms"))
    return report


def run(options: BenchOptions) -> BenchReport:
    """Run the bench (see the module docstring)."""
    if options.model:
        return _model_only(options)
    import torch

    from vitac.export.frames import episode_frames, split_frames
    from vitac.export.pipeline import ExportOptions, build_export, ort_runner, torch_runner, write_model
    from vitac.export.quantize import quantize_int8
    from vitac.export.synthetic import write_synthetic_episodes
    from vitac.export.verify import verify_session
    from vitac.export.wrapper import InferenceWrapper
    from vitac.runtime.episode import Episode, list_episodes
    from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
    from vitac.train.configuration import preset
    from vitac.train.model import ViTacACT
    from vitac.train.normalisation import NormalisationStats

    name = options.config or "small"
    paper = name == "paper"
    n = options.n(15 if paper else 40, 3 if paper else 8)
    cores = os.cpu_count() or 1
    torch.manual_seed(0)
    torch.set_num_threads(cores)
    cfg = preset(name)
    pc = cfg.policy
    cpu = cpu_int8()
    report = BenchReport("inference", config={
        "config": name, "top_size": list(pc.top_size), "tactile_size": list(pc.tactile_size),
        "chunk_size": pc.chunk_size, "d_model": pc.d_model, "n_decoder_layers": pc.n_decoder_layers,
        "batch": 1, "threads": cores, "repeats": n, "weights": "random init (seed 0)",
        "inputs": "synthetic episode frames (vitac.export.synthetic)", "cpu_int8": cpu.describe(),
        "cpu_int8_vnni": cpu.vnni, "torch": torch.__version__})
    with tempfile.TemporaryDirectory(prefix="vitac-bench-inference-") as tmp:
        tmp = Path(tmp)
        _log(f"writing synthetic episodes ({pc.top_size[0]}x{pc.top_size[1]})")
        write_synthetic_episodes(tmp / "episodes", n_episodes=4, n_frames=12, top_size=tuple(pc.top_size),
                                 tactile_size=tuple(pc.tactile_size))
        states, actions = [], []
        for p in list_episodes(tmp / "episodes"):
            with Episode.open(p) as ep:
                states.append(ep.qpos)
                actions.append(ep.action)
        stats = NormalisationStats.from_arrays(states, actions)
        model = ViTacACT(pc).eval()
        extra = {"preprocessing": {c: cfg.preprocessing_for(c) for c in ("top", "tactile")},
                 "train_config": cfg.model_dump(mode="json"), "dataset_fingerprint": None}
        _log("exporting fp32 (with verification)")
        art = build_export(model, pc, stats, extra, ExportOptions(data_dir=tmp / "episodes", verify_frames=8,
                                                                  random_batches=2))
        fp32_path = write_model(art.model, tmp / "fp32.onnx")
        report.config["model_mb"] = round(fp32_path.stat().st_size / 1e6, 1)
        frames = episode_frames(tmp / "episodes", extra["preprocessing"], 24, seed=1)
        calibration, held_out = split_frames(frames)
        frame = held_out[0]
        wrapper = InferenceWrapper(model, {k: getattr(stats, k) for k in
                                           ("state_mean", "state_std", "action_mean", "action_std")}).eval()
        t_in = (torch.from_numpy(frame[1][None]), torch.from_numpy(frame[2][None]), torch.from_numpy(frame[3][None]))

        flops = model_flops(wrapper, t_in)
        rates = gemm_gflops()
        gflops = max(rates.values())
        ceiling_ms = flops["total"] / gflops * 1e3
        report.config.update(gflop=round(flops["total"], 2), gflop_conv=round(flops["conv"], 2),
                             gflop_linear_attention=round(flops["linear_attention"], 2))
        for lib, rate in rates.items():
            report.results.append(figure(f"gemm_fp32_rate_{lib}", rate, "GFLOP/s", size=2048))
        report.results.append(figure("fp32_compute_ceiling", ceiling_ms, "ms"))

        _log("timing PyTorch eager")
        with torch.no_grad():
            t_torch = time_calls(lambda: wrapper(*t_in), n, warmup=2)
        report.results.append(summarise("torch_eager", t_torch, "ms"))

        _log("timing onnxruntime fp32 (OnnxPolicy, default config)")
        policy = OnnxPolicy.load(fp32_path, OnnxPolicyConfig(providers=["cpu"]))
        t_ort = _time_policy(policy, frame, n)
        report.results.append(summarise("ort_fp32", t_ort, "ms"))
        out = policy.predict(frame[1], frame[2], frame[3])
        with torch.no_grad():
            ref_a, ref_c = wrapper(*t_in)
        std = np.asarray(stats.action_std, np.float64)
        report.results.append(figure("ort_fp32_vs_torch_actions_max_abs", float(
            np.max(np.abs(out.actions - ref_a.numpy()[0]) / std)), "normalised"))
        report.results.append(figure("ort_fp32_vs_torch_completion_max_abs", float(
            np.max(np.abs(out.completion - ref_c.numpy()[0]))), "1"))
        med_torch, med_ort = float(np.median(t_torch)), float(np.median(t_ort))
        report.results.append(figure("speedup_ort_fp32_vs_torch", med_torch / med_ort, "x"))
        report.results.append(figure("ort_fp32_over_ceiling", med_ort / ceiling_ms, "x"))

        _log("timing PyTorch eager, 1 thread")
        torch.set_num_threads(1)
        with torch.no_grad():
            t_torch_1 = time_calls(lambda: wrapper(*t_in), max(3, n // 2), warmup=2)
        torch.set_num_threads(cores)
        report.results.append(summarise("torch_eager_threads_1", t_torch_1, "ms"))
        settings = {"threads_1": {"intra_op_threads": 1}, "opt_basic": {"graph_optimization": "basic"},
                    "opt_extended": {"graph_optimization": "extended"}}
        if options.quick:
            settings = {"threads_1": settings["threads_1"]}
        for label, over in settings.items():
            _log(f"timing onnxruntime fp32 setting {label}")
            p = OnnxPolicy.load(fp32_path, OnnxPolicyConfig(providers=["cpu"], **over))
            times = _time_policy(p, frame, max(3, n // 2))
            report.results.append(summarise(f"ort_fp32_{label}", times, "ms", setting=over))
            if label == "threads_1":
                report.results.append(figure("speedup_ort_fp32_vs_torch_threads_1",
                                             float(np.median(t_torch_1)) / float(np.median(times)), "x"))
            del p

        _log("profiling onnxruntime fp32")
        prof_runs = max(3, min(10, n // 2))
        prof = OnnxPolicy.load(fp32_path, OnnxPolicyConfig(providers=["cpu"], warmup_runs=0,
                                                           profile_prefix=str(tmp / "ort_profile")))
        prof.warm_up(2)
        for _ in range(prof_runs):
            prof.predict(frame[1], frame[2], frame[3])
        by_op = profile_by_op(prof.end_profiling(), prof_runs + 2)
        for op, ms in list(by_op.items())[:8]:
            report.results.append(figure(f"profile_fp32_{op}", ms, "ms"))
        del prof

        from vitac.export.frames import episode_samples
        from vitac.export.metadata import attach_metadata

        stats_np = {k: np.asarray(getattr(stats, k)) for k in ("state_mean", "state_std", "action_mean", "action_std")}
        variants = {"int8": ("mixed", 7), "int8_8bit": ("mixed", 8)}  # label -> (ops, weight bits)
        if not options.quick:
            variants.update(int8_conv=("conv", 7), int8_all=("all", 7))
        for label, (ops, bits) in variants.items():
            _log(f"quantizing {label} (QDQ, ops {ops}, {bits}-bit weights, {len(calibration)} calibration frames)")
            q = quantize_int8(art.model, calibration, weight_bits=bits, ops=ops)
            rep = verify_session("int8", ort_runner(q.model.SerializeToString(), exact_int8=True),
                                 torch_runner(wrapper), episode_samples(held_out), stats_np, raise_on_failure=False)
            _log(f"{label} error on held-out frames:\n" + rep.table())
            if bits > SATURATION_FREE_WEIGHT_BITS and not cpu.exact_8bit_weights:
                fast = verify_session("int8", ort_runner(q.model.SerializeToString()), torch_runner(wrapper),
                                      episode_samples(held_out), stats_np, raise_on_failure=False)
                for row in fast.rows:
                    if row.output.startswith("actions"):
                        report.results.append(figure(f"{label}_fast_path_vs_torch_actions_norm_mean_abs", row.mean_abs,
                                                     "normalised", max_abs=row.max_abs, bound=row.bound,
                                                     within_bound=row.ok, cpu=cpu.describe()))
            export_info = art.metadata.export.model_copy(update={"precision": "int8", "quantization": q.quantization,
                                                                 "verification": {"int8": rep.to_dict()}})
            attach_metadata(q.model, art.metadata.model_copy(update={"export": export_info}))
            int8_path = write_model(q.model, tmp / f"{label}.onnx")
            for row in rep.rows:
                key = "actions_norm" if row.output.startswith("actions") else "completion"
                report.results.append(figure(f"{label}_vs_torch_{key}_mean_abs", row.mean_abs, "normalised" if
                                             key == "actions_norm" else "1", max_abs=row.max_abs, bound=row.bound,
                                             within_bound=row.ok))
            report.config[f"{label}_quantized_nodes"] = q.quantized_nodes
            report.config[f"{label}_weight_bits"] = bits
            report.config[f"{label}_float_ops"] = q.kept_float.get("float ops", [])
            _log(f"timing onnxruntime {label}")
            p8 = OnnxPolicy.load(int8_path, OnnxPolicyConfig(providers=["cpu"]))
            report.config[f"{label}_exact_kernels"] = p8.int8_exact_kernels
            t_int8 = _time_policy(p8, frame, n)
            report.results.append(summarise(f"ort_{label}", t_int8, "ms"))
            report.results.append(figure(f"speedup_ort_{label}_vs_fp32", med_ort / float(np.median(t_int8)), "x"))
            del p8

    src = "issue 5 (measured on this machine)"
    if paper:
        for key, value in ISSUE_BASELINES_MS.items():
            report.baselines.append({"name": key, "unit": "ms", "median": value, "source": src})
        report.baselines.append({"name": "issue_target_fp32_ms", "unit": "ms", "median": 730.0, "source": src})
        report.results.append(figure("speedup_ort_fp32_vs_issue_torch_eager", ISSUE_BASELINES_MS[
            "pytorch_eager_paper"] / med_ort, "x", note="against the issue's figure, not this run's"))
    return report
