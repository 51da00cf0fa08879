"""``vitac export RUN_OR_CHECKPOINT --out model.onnx [--fp16 | --int8 [--int8-weights 7bit|8bit]] [--no-verify]``.

Writes one self-describing ONNX file (see docs/onnx-contract.md) after checking
onnxruntime against PyTorch on episode frames (``--data DIR``, or the run's dataset when
the checkpoint records it) and random inputs. Exits non-zero, writing nothing, when the
check fails past its tolerance (fp32: 1e-4 absolute on normalised actions).
"""
from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", type=Path, help="run directory (uses checkpoints/best) or checkpoint directory")
    parser.add_argument("--out", type=Path, required=True, help="the .onnx file to write")
    variant = parser.add_mutually_exclusive_group()
    variant.add_argument("--fp16", action="store_true", help="half-precision variant for GPU providers "
                                                             "(float32/uint8 inputs and outputs kept)")
    variant.add_argument("--int8", action="store_true", help="static int8 (QDQ) variant for CPUs with fast int8 "
                                                             "dot products; calibrated on --data frames")
    parser.add_argument("--no-verify", action="store_true", help="skip the onnxruntime-vs-PyTorch check")
    parser.add_argument("--data", type=Path, default=None, help="episode directory for verification and "
                                                                "calibration frames")
    parser.add_argument("--exporter", choices=["dynamo", "torchscript"], default="dynamo",
                        help="torch.onnx exporter (default dynamo: the cleaner graph)")
    parser.add_argument("--verify-frames", type=int, default=12, help="episode frames in the check")
    parser.add_argument("--calibration-frames", type=int, default=32, help="int8 calibration frames")
    parser.add_argument("--int8-weights", choices=["7bit", "8bit"], default="7bit",
                        help="int8 weight width (default 7bit: exact on every CPU, x86 with or without VNNI and "
                             "Arm; 8bit: finer weights for a known x86-with-VNNI or Arm target, run on slower exact "
                             "kernels on x86 without VNNI)")
    parser.add_argument("--reduce-range", dest="int8_weights", action="store_const", const="7bit",
                        help="same as --int8-weights 7bit (the default; kept for old command lines)")
    parser.add_argument("--int8-ops", choices=["conv", "mixed", "all"], default="mixed",
                        help="int8: which weight ops to quantize (default mixed: convolutions and the transformer "
                             "linears except the feed-forward's second; all: also that one, faster but far less "
                             "accurate; conv: convolutions only)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args: argparse.Namespace) -> int:
    from vitac.export.pipeline import ExportOptions, export_checkpoint

    precision = "fp16" if args.fp16 else "int8" if args.int8 else "fp32"
    options = ExportOptions(precision=precision, verify=not args.no_verify, data_dir=args.data,
                            exporter=args.exporter, verify_frames=args.verify_frames,
                            calibration_frames=args.calibration_frames,
                            int8_weight_bits=int(args.int8_weights.removesuffix("bit")),
                            int8_ops=args.int8_ops,
                            quiet=args.quiet)
    artifact = export_checkpoint(args.checkpoint, args.out, options)
    size = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({precision}, {size:.1f} MB, schema vitac-policy/1, "
          f"{'verified' if artifact.reports else 'NOT verified'})")
    q = artifact.metadata.export.quantization
    if q is not None:
        print(f"  int8: {q.weight_bits}-bit weights, for {q.targets}")
    if artifact.kept_float32:
        for reason, names in artifact.kept_float32.items():
            shown = ", ".join(names[:6]) + (f", ... ({len(names)})" if len(names) > 6 else "")
            print(f"  kept float32 [{reason}]: {shown or '-'}")
    return 0
