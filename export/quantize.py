"""The int8 variant: onnxruntime static quantization (QDQ), calibrated on episode frames.

For CPUs with fast int8 dot products (the Jetson Orin's Arm cores with SDOT/I8MM, x86 with
AVX-VNNI or AVX512-VNNI), where int8 convolutions and matmuls run up to several times faster
than fp32. Choices:

- QDQ format, activations uint8 (asymmetric), weights int8 per output channel (U8S8: the
  fast path of onnxruntime's MLAS kernels on x86 and Arm);
- weights 7-bit by default (``weight_bits=7``, onnxruntime's ``reduce_range``: values in
  ``[-64, 64]``), so one file gives the same integer results on every CPU it may run on. On
  x86 without VNNI (AVX2, AVX-512 without VNNI) the u8 x s8 kernel adds each *pair* of
  products into a saturating int16 (``VPMADDUBSW``): with 7-bit weights a pair sum is at most
  ``2 * 255 * 64 = 32640 <= 32767`` and cannot saturate; with 8-bit ones it reaches
  ``2 * 255 * 127 = 64770`` and is clipped (a random-init ``small`` model on a 2-core AMD EPYC,
  AVX2 without VNNI: mean normalised action error 0.100 against the 0.02 bound). VNNI
  (``VPDPBUSD``, int32 accumulation) and Arm (``SDOT``/``UDOT`` or widening multiplies) never
  saturate. The cost is half the weight resolution, measured as mean / max normalised action
  error vs fp32 on held-out frames, 7-bit against 8-bit computed exactly: that ``small`` model
  0.0123 / 0.064 against 0.0104 / 0.049, the ``paper`` one (480 px) 0.0155 / 0.080 against
  0.0088 / 0.038 (docs/onnx-contract.md, with latencies). ``weight_bits=8`` is the opt-in for a
  known VNNI or Arm target; the runtime runs such a file on x86 without VNNI with onnxruntime's
  exact, slower u8 x u8 kernels (:mod:`vitac.runtime.int8_cpu`). The choice is recorded in the
  metadata (``export.quantization``: :func:`quantization_info`);
- what is quantized (``ops``): ``mixed`` (default) = the convolutions (the two ResNet18s,
  33.5 of the paper model's 50 GFLOP) and the transformer's weight ``MatMul``/``Gemm``
  *except the feed-forward's second linear* (the one fed by a ``ReLU``): its input is
  heavy-tailed and does not fit one per-tensor 8-bit scale. Measured on a trained
  ``small`` sim policy (F's run, epoch 55, held-out sim frames), mean / max normalised
  action error: ``all`` weight ops 0.039 / 0.48 (bound 0.02), ``mixed`` 0.0056 / 0.08,
  ``conv`` only 0.0028 / 0.06; the second linear alone accounts for 0.036. ``conv`` and
  ``all`` stay selectable (``--int8-ops``);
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
of the action std, mean completion error <= 0.02), computed with exact integer products
whatever the exporting CPU (:func:`vitac.export.pipeline.ort_runner` ``exact_int8``): what
every target the file is made for computes.
"""
from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnx

from vitac.export.fp16 import float32_nodes
from vitac.runtime.int8_cpu import WEIGHT_BITS_TARGETS
from vitac.runtime.model_metadata import QuantizationInfo

__all__ = ["QUANTIZED_OPS", "INT8_OPS", "WEIGHT_BITS", "CALIBRATION_GROUP", "Int8Result", "io_path_nodes",
           "after_relu_nodes", "quantization_info", "quantize_int8"]

QUANTIZED_OPS = ("Conv", "MatMul", "Gemm")
#: ``ops`` choices: which weight ops are quantized.
INT8_OPS = ("conv", "mixed", "all")
#: ``weight_bits`` choices: 7 (default, exact on every CPU) or 8 (x86 with VNNI, Arm).
WEIGHT_BITS = (7, 8)
CALIBRATION_GROUP = 4


@dataclasses.dataclass
class Int8Result:
    """The quantized model, the float nodes it keeps, the count of quantized ones, its metadata record."""

    model: onnx.ModelProto
    kept_float: dict[str, list[str]]
    quantized_nodes: int
    calibration_frames: int
    quantization: QuantizationInfo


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


def after_relu_nodes(model: onnx.ModelProto) -> list[str]:
    """Weight ``MatMul``/``Gemm`` nodes whose activation input comes from a ``Relu`` (FFN second linear)."""
    producers = {o: n for n in model.graph.node for o in n.output}
    weights = {i.name for i in model.graph.initializer}
    out = []
    for node in model.graph.node:
        if node.op_type in ("MatMul", "Gemm"):
            acts = [i for i in node.input[:2] if i not in weights]
            if len(acts) == 1 and acts[0] in producers and producers[acts[0]].op_type == "Relu":
                out.append(node.name)
    return out


def quantization_info(weight_bits: int, ops: str, calibration_frames: int) -> QuantizationInfo:
    """The ``export.quantization`` record of an int8 file (:class:`~vitac.runtime.model_metadata.QuantizationInfo`)."""
    return QuantizationInfo(kind="int8-qdq", activations="uint8", weights="int8 per-channel", weight_bits=weight_bits,
                            targets=WEIGHT_BITS_TARGETS[weight_bits], ops=ops, calibration_frames=calibration_frames)


def quantize_int8(model: onnx.ModelProto, calibration: Sequence[tuple], weight_bits: int = 7,
                  ops: str = "mixed") -> Int8Result:
    """Static QDQ quantization of ``model`` calibrated on ``calibration`` frames.

    Args:
        model: the verified fp32 graph (not modified).
        calibration: frames ``(name, state, top, tactile)`` from :func:`~vitac.export.frames.episode_frames`.
        weight_bits: 7 (default: weights in ``[-64, 64]``, exact on every CPU) or 8 (``[-127, 127]``,
            for a known target with x86 VNNI or Arm; see the module docstring).
        ops: ``conv`` | ``mixed`` | ``all`` (see the module docstring).

    Raises:
        ValueError: no calibration frames, or an unknown ``ops`` or ``weight_bits``.
    """
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    if not calibration:
        raise ValueError("int8 quantization needs calibration frames from episode files")
    if ops not in INT8_OPS:
        raise ValueError(f"int8 ops {ops!r}: expected one of {INT8_OPS}")
    if weight_bits not in WEIGHT_BITS:
        raise ValueError(f"int8 weight_bits {weight_bits!r}: expected one of {WEIGHT_BITS}")
    # onnxruntime computes the ranges every `group` frames and fails ("No data is collected")
    # when the frame count is a multiple of it: pick a group size that leaves a remainder.
    group = next((g for g in (CALIBRATION_GROUP, 3, 5, 7, 6, 2) if len(calibration) % g), None)
    keep = float32_nodes(model)
    weights = {i.name for i in model.graph.initializer}
    keep["attention"] = [n.name for n in model.graph.node  # activation x activation (Q K^T, A V)
                         if n.op_type == "MatMul" and not any(i in weights for i in n.input)]
    keep["io_path"] = io_path_nodes(model)
    if ops == "mixed":
        keep["ffn_second_linear"] = after_relu_nodes(model)
    exclude = sorted({n for names in keep.values() for n in names})
    op_types = list(QUANTIZED_OPS) if ops != "conv" else ["Conv"]
    n_quant = sum(1 for n in model.graph.node if n.op_type in op_types and n.name not in exclude)
    with tempfile.TemporaryDirectory(prefix="vitac-int8-") as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        onnx.save_model(model, src)
        quantize_static(str(src), str(dst), _Reader(calibration), quant_format=QuantFormat.QDQ,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True,
                        reduce_range=weight_bits == 7, op_types_to_quantize=op_types,
                        nodes_to_exclude=exclude, calibrate_method=CalibrationMethod.MinMax,
                        extra_options={"CalibMaxIntermediateOutputs": group,
                                       "ActivationSymmetric": False, "WeightSymmetric": True})
        quantized = onnx.load_model(dst)
    quantized.ir_version = max(model.ir_version, 8)
    keep["float ops"] = sorted({n.op_type for n in quantized.graph.node
                                if n.op_type not in ("QuantizeLinear", "DequantizeLinear")
                                and not (n.op_type in op_types and n.name not in exclude)})
    return Int8Result(quantized, keep, n_quant, len(calibration),
                      quantization_info(weight_bits, ops, len(calibration)))
