"""The int8 variant: onnxruntime static quantization (QDQ), calibrated on episode frames.

For CPUs with fast int8 dot products (the Jetson Orin's Arm cores with SDOT/I8MM, x86 with
AVX-VNNI or AVX512-VNNI), where int8 convolutions and matmuls run up to several times faster
than fp32. Choices:

- QDQ format, activations uint8 (asymmetric), weights int8 per output channel (U8S8: the
  fast path of onnxruntime's MLAS kernels on x86 and Arm);
- only the convolutions (the two ResNet18s: 33.5 of the paper model's 50 GFLOP) are
  quantized by default. The transformer's ``MatMul``/``Gemm`` stay float: with per-tensor
  activation scales its post-LayerNorm activations (a few large outlier channels, as in
  any transformer) lose too much; measured on a trained ``small`` sim policy (held-out sim
  frames): all weight ops int8 -> mean action error 0.039 (bound 0.02), convolutions only
  -> 0.0028. ``matmul=True`` (``--int8-matmul``) quantizes them too, for experiments;
- always float: the input normalisation and the action de-normalisation (raw units),
  ``LayerNormalization``, ``Softmax``, the attention products ``Q K^T`` and ``A V``, the
  positional additions, the residual ``Add``s, the completion ``Sigmoid``, and the state
  input path and the output heads (:func:`io_path_nodes`: a few kFLOP, but the actions are
  the state plus a small motion, so 8-bit steps there land directly in the actions);
- MinMax calibration over frames from episode files (preprocessed like the runtime does),
  computed in groups of :data:`CALIBRATION_GROUP` frames to bound memory (the augmented
  graph returns every activation; at 480x480 one frame's are ~1 GB).

Its error is reported on *held-out* frames (other episodes than the calibration ones) and
bounded by :data:`vitac.export.verify.TOLERANCES` ``["int8"]`` (mean action error <= 2 %
of the action std, mean completion error <= 0.02).
"""
from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnx

from vitac.export.fp16 import float32_nodes

__all__ = ["QUANTIZED_OPS", "CALIBRATION_GROUP", "Int8Result", "io_path_nodes", "quantize_int8"]

QUANTIZED_OPS = ("Conv", "MatMul", "Gemm")  # what may be quantized; MatMul/Gemm only with matmul=True
CALIBRATION_GROUP = 4


@dataclasses.dataclass
class Int8Result:
    """The quantized model, the float nodes it keeps, and the count of quantized ones."""

    model: onnx.ModelProto
    kept_float: dict[str, list[str]]
    quantized_nodes: int
    calibration_frames: int


class _Reader:
    """onnxruntime ``CalibrationDataReader`` over preprocessed episode frames (batch 1)."""

    def __init__(self, frames: Sequence[tuple]):
        self._frames = list(frames)
        self._i = 0

    def get_next(self):
        if self._i >= len(self._frames):
            return None
        _, state, top, tactile = self._frames[self._i]
        self._i += 1
        return {"state": state[None].astype(np.float32), "top": top[None], "tactile": tactile[None]}

    def rewind(self) -> None:
        self._i = 0


def io_path_nodes(model: onnx.ModelProto) -> list[str]:
    """Nodes on the state input path and the output heads, kept float in int8 (negligible FLOPs).

    Forward from the ``state`` input up to the first ``Concat`` (the state token's
    projection), and backward from the graph outputs up to the last ``LayerNormalization``
    (the action and completion heads). The predicted actions are the current state plus a
    small motion, so 8-bit steps on either path show up directly in the actions.
    """
    consumers: dict[str, list] = {}
    producers: dict[str, onnx.NodeProto] = {}
    for node in model.graph.node:
        for i in node.input:
            consumers.setdefault(i, []).append(node)
        for o in node.output:
            producers[o] = node
    out: set[str] = set()
    todo = ["state"]
    while todo:
        for node in consumers.get(todo.pop(), []):
            if node.op_type != "Concat" and node.name not in out:
                out.add(node.name)
                todo.extend(node.output)
    todo = [o.name for o in model.graph.output]
    while todo:
        node = producers.get(todo.pop())
        if node is not None and node.op_type != "LayerNormalization" and node.name not in out:
            out.add(node.name)
            todo.extend(node.input)
    return sorted(out)


def quantize_int8(model: onnx.ModelProto, calibration: Sequence[tuple], reduce_range: bool = False,
                  matmul: bool = False) -> Int8Result:
    """Static QDQ quantization of ``model`` calibrated on ``calibration`` frames.

    Args:
        model: the verified fp32 graph (not modified).
        calibration: frames ``(name, state, top, tactile)`` from :func:`~vitac.export.frames.episode_frames`.
        reduce_range: quantize weights to 7 bits (for x86 CPUs without VNNI, where the
            u8 x s8 pair-sum instruction can saturate); off for VNNI and Arm.
        matmul: quantize the transformer's weight ``MatMul``/``Gemm`` too (see the module docstring).

    Raises:
        ValueError: no calibration frames.
    """
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    if not calibration:
        raise ValueError("int8 quantization needs calibration frames from episode files")
    # onnxruntime computes the ranges every `group` frames and fails ("No data is collected")
    # when the frame count is a multiple of it: pick a group size that leaves a remainder.
    group = next((g for g in (CALIBRATION_GROUP, 3, 5, 7, 6, 2) if len(calibration) % g), None)
    keep = float32_nodes(model)
    weights = {i.name for i in model.graph.initializer}
    keep["attention"] = [n.name for n in model.graph.node  # activation x activation (Q K^T, A V)
                         if n.op_type == "MatMul" and not any(i in weights for i in n.input)]
    keep["io_path"] = io_path_nodes(model)
    exclude = sorted({n for names in keep.values() for n in names})
    ops = list(QUANTIZED_OPS) if matmul else ["Conv"]
    n_quant = sum(1 for n in model.graph.node if n.op_type in ops and n.name not in exclude)
    with tempfile.TemporaryDirectory(prefix="vitac-int8-") as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        onnx.save_model(model, src)
        quantize_static(str(src), str(dst), _Reader(calibration), quant_format=QuantFormat.QDQ,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True,
                        reduce_range=reduce_range, op_types_to_quantize=ops,
                        nodes_to_exclude=exclude, calibrate_method=CalibrationMethod.MinMax,
                        extra_options={"CalibMaxIntermediateOutputs": group,
                                       "ActivationSymmetric": False, "WeightSymmetric": True})
        quantized = onnx.load_model(dst)
    quantized.ir_version = max(model.ir_version, 8)
    keep["float ops"] = sorted({n.op_type for n in quantized.graph.node
                                if n.op_type not in ("QuantizeLinear", "DequantizeLinear")
                                and not (n.op_type in ops and n.name not in exclude)})
    return Int8Result(quantized, keep, n_quant, len(calibration))
