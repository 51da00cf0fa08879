"""Checkpoint -> verified, self-describing ONNX file: the steps of ``vitac export``.

Build apart from run: :func:`build_export` produces an inspectable :class:`ExportArtifact`
(the ONNX model in memory, its metadata and its verification report) and
:func:`write_model` writes it atomically. The steps (each shown with its time on stderr):

1. load the checkpoint (or take a model handed in, as the bench does);
2. wrap it for raw-unit inference (:mod:`vitac.export.wrapper`: CVAE encoder removed, ``z = 0``);
3. trace it to ONNX (opset 17, IR 8, dynamic batch; :mod:`vitac.export.onnx_export`);
4. gather inputs: frames from episode files (``--data`` or the run's dataset) and random ones;
5. verify fp32 onnxruntime against PyTorch (max abs error <= 1e-4 on normalised actions);
6. optionally convert to fp16 or quantize to int8 and verify that against PyTorch too;
7. embed the metadata (with the verification report) and write one file.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vitac.runtime.errors import ConfigError, ModelError
from vitac.runtime.model_metadata import ModelMetadata

__all__ = ["ExportOptions", "ExportArtifact", "Steps", "resolve_checkpoint", "ort_runner", "torch_runner",
           "build_export", "write_model", "export_checkpoint"]

Precision = Literal["fp32", "fp16", "int8"]


@dataclasses.dataclass
class ExportOptions:
    """What ``vitac export`` was asked for.

    Attributes:
        precision: ``fp32`` (default), ``fp16`` (GPU providers) or ``int8`` (static QDQ).
        verify: run the onnxruntime-vs-PyTorch check (on by default).
        data_dir: episode files for verification/calibration frames (None = the run's, if recorded).
        exporter: ``dynamo`` (default) or ``torchscript``.
        verify_frames: episode frames used by the check.
        random_batches: random batches (of 2, which also exercises the dynamic batch).
        calibration_frames: int8 calibration frames (held-out frames are extra, other episodes).
        int8_weight_bits: 7 (default: exact on every CPU) or 8 (for a known x86 VNNI or Arm
            target): the int8 weights' width (see :mod:`vitac.export.quantize`).
        int8_ops: ``mixed`` (default), ``conv`` or ``all``: which weight ops int8 quantizes
            (see :mod:`vitac.export.quantize`).
        seed: for frame choice and random inputs.
        quiet: no progress lines.
    """

    precision: Precision = "fp32"
    verify: bool = True
    data_dir: Path | None = None
    exporter: Literal["dynamo", "torchscript"] = "dynamo"
    verify_frames: int = 12
    random_batches: int = 3
    calibration_frames: int = 32
    int8_weight_bits: Literal[7, 8] = 7
    int8_ops: Literal["conv", "mixed", "all"] = "mixed"
    seed: int = 0
    quiet: bool = False

    def __post_init__(self) -> None:
        if self.precision not in ("fp32", "fp16", "int8"):
            raise ConfigError("precision", self.precision, "expected fp32, fp16 or int8")
        if self.exporter not in ("dynamo", "torchscript"):
            raise ConfigError("exporter", self.exporter, "expected dynamo or torchscript")
        for name in ("verify_frames", "random_batches", "calibration_frames"):
            if getattr(self, name) < 0:
                raise ConfigError(name, getattr(self, name), "must be >= 0")
        if self.int8_ops not in ("conv", "mixed", "all"):
            raise ConfigError("int8_ops", self.int8_ops, "expected conv, mixed or all")
        if self.int8_weight_bits not in (7, 8):
            raise ConfigError("int8_weight_bits", self.int8_weight_bits, "expected 7 or 8")
        if self.precision == "int8" and self.calibration_frames < 1:
            raise ConfigError("calibration_frames", self.calibration_frames, "int8 needs at least one frame")
        if self.data_dir is not None:
            self.data_dir = Path(self.data_dir)


@dataclasses.dataclass
class ExportArtifact:
    """An export in memory: the graph, its metadata, and the verification reports."""

    model: Any  # onnx.ModelProto, metadata attached
    metadata: ModelMetadata
    reports: dict[str, Any]  # precision -> VerificationReport
    kept_float32: dict[str, list[str]] | None = None


class Steps:
    """Numbered progress lines on stderr: ``[3/7] trace to ONNX (dynamo) ... 12.4 s``."""

    def __init__(self, total: int, quiet: bool = False):
        self.total, self.quiet, self.i = total, quiet, 0

    def __call__(self, title: str):
        steps = self

        class _Step:
            def __enter__(self_inner):
                steps.i += 1
                self_inner.t0 = time.perf_counter()
                if not steps.quiet:
                    print(f"[{steps.i}/{steps.total}] {title} ...", end="", file=sys.stderr, flush=True)
                return self_inner

            def __exit__(self_inner, exc_type, exc, tb):
                if not steps.quiet:
                    dt = time.perf_counter() - self_inner.t0
                    print(f" {'failed' if exc_type else 'done'} in {dt:.1f} s", file=sys.stderr, flush=True)
                return False

        return _Step()

    def note(self, text: str) -> None:
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory from a run directory (``RUN/checkpoints/best``) or a checkpoint itself.

    Raises:
        ConfigError: neither a checkpoint nor a run with a ``best`` or ``last`` checkpoint.
    """
    path = Path(path)
    if (path / "checkpoint.json").is_file():
        return path
    for name in ("best", "last"):
        if (path / "checkpoints" / name / "checkpoint.json").is_file():
            return path / "checkpoints" / name
    raise ConfigError("checkpoint", str(path), "not a checkpoint directory (no checkpoint.json) nor a run "
                      "directory with checkpoints/best or checkpoints/last")


def ort_runner(model_bytes: bytes, threads: int = 0, exact_int8: bool = False):
    """``(state, top, tactile) -> (actions, completion)`` on onnxruntime's CPU provider.

    ``exact_int8``: exact int8 products on any CPU (onnxruntime's u8 x u8 kernels for 8-bit
    weights on x86; a no-op for 7-bit weights and off x86), i.e. what an int8 file's targets
    compute, not this CPU's saturating fast path (:mod:`vitac.runtime.int8_cpu`).
    """
    import onnxruntime as ort

    from vitac.runtime.int8_cpu import EXACT_KERNELS_CONFIG_KEY

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.log_severity_level = 3
    if exact_int8:
        opts.add_session_config_entry(EXACT_KERNELS_CONFIG_KEY, "1")
    session = ort.InferenceSession(model_bytes, opts, providers=["CPUExecutionProvider"])

    def run(state, top, tactile):
        return tuple(session.run(["actions", "completion"], {"state": state, "top": top, "tactile": tactile}))

    return run


def torch_runner(wrapper):
    """The PyTorch reference: the same wrapper, eager, float32."""
    import torch

    def run(state, top, tactile):
        with torch.no_grad():
            a, c = wrapper(torch.from_numpy(state), torch.from_numpy(top), torch.from_numpy(tactile))
        return a.numpy(), c.numpy()

    return run


def _stats_dict(stats: Any) -> dict[str, np.ndarray]:
    return {k: np.asarray(getattr(stats, k), np.float32) for k in ("state_mean", "state_std", "action_mean",
                                                                    "action_std")}


def _n_steps(options: ExportOptions) -> int:
    """Steps of :func:`build_export`: wrap, trace, gather, [verify], [convert], [verify variant]."""
    variant = options.precision != "fp32"
    return 3 + int(options.verify) + int(variant) + int(variant and options.verify)


def build_export(model: Any, policy_config: Any, stats: Any, extra: dict[str, Any],
                 options: ExportOptions | None = None, source: str | None = None,
                 steps: Steps | None = None, traced: Any = None) -> ExportArtifact:
    """Export, verify and describe one model (steps 2-7 of the module docstring, minus writing).

    Args:
        model: a ``ViTacACT``.
        policy_config: its ``PolicyConfig``.
        stats: its ``NormalisationStats``.
        extra: the checkpoint's extra dict (``preprocessing``, ``train_config``, ``dataset_fingerprint``...).
        options: see :class:`ExportOptions`.
        source: the checkpoint path (recorded in the metadata).
        traced: an fp32 ``onnx.ModelProto`` already traced from this very model (skips step 3;
            for deriving several variants from one trace).

    Raises:
        VerificationError: a variant disagrees with PyTorch past its bounds.
        ConfigError: int8 asked for without episode frames.
        ModelError: the exporter or the checker failed.
    """
    import torch

    from vitac.export import fp16 as fp16_mod
    from vitac.export.frames import episode_frames, episode_samples, random_samples, split_frames
    from vitac.export.metadata import attach_metadata, build_metadata
    from vitac.export.onnx_export import IR_VERSION, OPSET, export_onnx
    from vitac.export.verify import verify_session
    from vitac.export.wrapper import InferenceWrapper
    from vitac.runtime.preprocessing import ImagePreprocessing

    options = options or ExportOptions()
    steps = steps or Steps(_n_steps(options), options.quiet)
    stats_np = _stats_dict(stats)
    pc = policy_config.model_dump(mode="json")
    preprocessing = dict(extra.get("preprocessing") or {})
    for cam, key in (("top", "top_size"), ("tactile", "tactile_size")):
        preprocessing.setdefault(cam, {"crop": None, "size": list(pc[key]), "interpolation": "area",
                                       "start_frame": cam == "top" and bool(pc.get("top_start_frame"))})
    shapes = {cam: ImagePreprocessing.model_validate(preprocessing[cam]).input_shape() for cam in ("top", "tactile")}
    data_dir = options.data_dir or extra.get("data_dir")
    if options.precision == "int8" and data_dir is None:
        raise ConfigError("data", None, "int8 quantization is calibrated on episode frames: pass --data DIR")

    with steps("wrap for raw-unit inference (z = 0, normalisation in the graph)"):
        wrapper = InferenceWrapper(model, stats_np).eval()
        gen = torch.Generator().manual_seed(options.seed)
        example = (torch.from_numpy(random_samples(1, 2, shapes, stats_np, options.seed)[0].state),
                   torch.randint(0, 256, (2, *shapes["top"]), dtype=torch.uint8, generator=gen),
                   torch.randint(0, 256, (2, *shapes["tactile"]), dtype=torch.uint8, generator=gen))
    with steps(f"trace to ONNX ({options.exporter}, opset {OPSET}, IR {IR_VERSION}, dynamic batch)"
               + (" (given)" if traced is not None else "")):
        fp32 = (export_onnx(wrapper, example, exporter=options.exporter) if traced is None
                else type(traced).FromString(traced.SerializeToString()))  # a copy: metadata is attached to it

    def describe(precision: str, verification: dict | None, quantization: Any = None) -> ModelMetadata:
        return build_metadata(policy_config=pc, train_config=dict(extra.get("train_config") or {}),
                              preprocessing=preprocessing, stats=stats_np, precision=precision, opset=OPSET,
                              ir_version=IR_VERSION, source=source,
                              dataset_fingerprint=extra.get("dataset_fingerprint") or None,
                              exporter=options.exporter, torch_version=torch.__version__, verification=verification,
                              quantization=quantization)

    frames: list[tuple] = []
    need_frames = options.verify or options.precision == "int8"
    with steps("gather inputs (episode frames, random)" if need_frames else "gather inputs (skipped)"):
        if need_frames and data_dir is not None:
            n = options.verify_frames + (options.calibration_frames if options.precision == "int8" else 0)
            frames = episode_frames(data_dir, preprocessing, n, options.seed)
        randoms = random_samples(options.random_batches, 2, shapes, stats_np, options.seed + 1)
    if need_frames and data_dir is None:
        steps.note("      no episode files (no --data and the checkpoint records none): random inputs only")
    calibration, held_out = (split_frames(frames) if options.precision == "int8" else ([], frames))
    samples = episode_samples(held_out, batch=1) + randoms
    reference = torch_runner(wrapper)
    reports: dict[str, Any] = {}
    if options.verify:
        with steps("verify fp32 onnxruntime vs PyTorch"):
            reports["fp32"] = verify_session("fp32", ort_runner(fp32.SerializeToString()), reference, samples,
                                             stats_np, raise_on_failure=False)
        steps.note(reports["fp32"].table())
        if not reports["fp32"].ok:
            from vitac.export.verify import VerificationError

            raise VerificationError(reports["fp32"])
    final, kept, quantization = fp32, None, None
    if options.precision == "fp16":
        with steps("convert to fp16 (float32 I/O; normalisation, positions, LayerNorm, Softmax kept float32)"):
            res = fp16_mod.convert_to_fp16(fp32)
            final, kept = res.model, res.kept_float32
    elif options.precision == "int8":
        from vitac.export.quantize import quantize_int8

        with steps(f"quantize to int8 (QDQ, ops {options.int8_ops}, {options.int8_weight_bits}-bit weights, "
                   f"calibrated on {len(calibration)} episode frames)"):
            res = quantize_int8(fp32, calibration, weight_bits=options.int8_weight_bits, ops=options.int8_ops)
            final, kept, quantization = res.model, res.kept_float, res.quantization
    if options.precision != "fp32":
        import onnx

        try:
            onnx.checker.check_model(final)
        except Exception as exc:
            raise ModelError(f"the {options.precision} graph fails the ONNX checker: {exc}") from exc
    if options.precision != "fp32" and options.verify:
        with steps(f"verify {options.precision} onnxruntime (CPU) vs PyTorch"):
            runner = ort_runner(final.SerializeToString(), exact_int8=options.precision == "int8")
            reports[options.precision] = verify_session(options.precision, runner, reference, samples, stats_np,
                                                        raise_on_failure=False)
        steps.note(reports[options.precision].table())
        if not reports[options.precision].ok:
            from vitac.export.verify import VerificationError

            raise VerificationError(reports[options.precision])
    verification = None
    if reports:
        verification = {precision: r.to_dict() for precision, r in reports.items()}
    metadata = describe(options.precision, verification, quantization)
    attach_metadata(final, metadata)
    return ExportArtifact(final, metadata, reports, kept)


def write_model(model: Any, out: str | Path) -> Path:
    """Write an ONNX model to ``out`` atomically (temporary file in the same folder, fsync, rename).

    Raises:
        ModelError: the serialised model is over 2 GB (single-file limit).
    """
    out = Path(out)
    data = model.SerializeToString()
    if len(data) >= 2 * 1024 ** 3:
        raise ModelError(f"model is {len(data) / 1e9:.2f} GB: over the 2 GB single-file limit")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.tmp-", dir=out.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; a model is read by the daemon's user
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def _recorded_data_dir(checkpoint: Path) -> Path | None:
    """The episode directory a checkpoint or its run recorded (``data_dir`` key), if it still exists."""
    candidates = [checkpoint / "checkpoint.json", checkpoint.parent.parent / "run.json",
                  checkpoint.parent.parent / "config.json"]
    for doc_path in candidates:
        try:
            doc = json.loads(doc_path.read_text())
        except (OSError, ValueError):
            continue
        for value in (doc.get("data_dir"), (doc.get("train_config") or {}).get("data_dir")):
            if isinstance(value, str) and Path(value).is_dir():
                return Path(value)
    return None


def export_checkpoint(checkpoint: str | Path, out: str | Path, options: ExportOptions | None = None) -> ExportArtifact:
    """``vitac export``: load ``checkpoint`` (or a run's best), export, verify, write ``out``.

    Raises:
        CheckpointError: an unreadable checkpoint.
        VerificationError: a variant disagrees with PyTorch past its bounds (nothing written).
    """
    from vitac.train.checkpoint import load_checkpoint

    options = options or ExportOptions()
    steps = Steps(2 + _n_steps(options), options.quiet)
    with steps("load checkpoint"):
        path = resolve_checkpoint(checkpoint)
        model, config, stats, extra = load_checkpoint(path)
        extra = dict(extra)
        if options.data_dir is None:  # the dataset the run recorded, if it did and it is still there
            recorded = _recorded_data_dir(path)
            if recorded is not None:
                extra["data_dir"] = recorded
    artifact = build_export(model, config, stats, extra, options, source=str(path), steps=steps)
    with steps(f"write {out}"):
        write_model(artifact.model, out)
    return artifact
