"""The half-precision variant of an exported graph, for GPU providers (CUDA, TensorRT).

Weights and most compute become float16; the graph's inputs and outputs keep their types
(``state`` float32, ``top``/``tactile`` uint8, ``actions``/``completion`` float32), so the
runtime feeds an fp16 file exactly like an fp32 one. Kept in float32 (issue 5), with casts
inserted at the boundaries by onnxruntime's converter:

- the input normalisation (uint8 -> float, ``/255``, ImageNet mean/std; state
  ``(s - mean) / std``) and the action de-normalisation: raw-unit values such as positions
  in [m] near 0.5 with a spread of millimetres lose their last digits in float16;
- the positional encodings (the constant-folded sinusoidal/learned tables added to queries
  and keys; fp16 would quantise the 2D sine table);
- ``LayerNormalization`` and ``Softmax`` (variance and exponent sums overflow or lose
  precision in float16), on top of the converter's default block list.

On a CPU the fp16 file runs (the check below does) but is not faster: onnxruntime's CPU
provider computes most fp16 ops through float32 casts. It is meant for GPUs.
"""
from __future__ import annotations

import dataclasses

import onnx

from vitac.export.wrapper import NORMALISATION_SCOPE

__all__ = ["FP32_OPS", "NORMALISATION_PREFIXES", "Fp16Result", "float32_nodes", "convert_to_fp16"]

#: Op types kept float32 in addition to onnxruntime's default block list.
FP32_OPS = ("LayerNormalization", "Softmax")
#: Initializer name prefixes of the wrapper's normalisation buffers (vitac.export.wrapper).
NORMALISATION_PREFIXES = tuple(f"{scope}." for scope in NORMALISATION_SCOPE)


@dataclasses.dataclass
class Fp16Result:
    """The converted model and what stayed float32 (node names by reason)."""

    model: onnx.ModelProto
    kept_float32: dict[str, list[str]]


def _is_positional(init: onnx.TensorProto) -> bool:
    """A constant-folded position table: float, ``(1, S, D)``, not a named parameter."""
    return (init.data_type == onnx.TensorProto.FLOAT and len(init.dims) == 3 and init.dims[0] == 1
            and init.dims[1] > 1 and not init.name.startswith("model."))


def float32_nodes(model: onnx.ModelProto) -> dict[str, list[str]]:
    """Names of the nodes that must stay float32, grouped by reason.

    Reasons: ``normalisation`` (nodes reading the wrapper's normalisation buffers, or the
    uint8 image inputs), ``positional`` (nodes adding a position table), and one key per
    op type in :data:`FP32_OPS`.
    """
    inits = {i.name: i for i in model.graph.initializer}
    graph_inputs = {i.name for i in model.graph.input}
    out: dict[str, list[str]] = {"normalisation": [], "positional": [], **{op: [] for op in FP32_OPS}}
    for node in model.graph.node:
        if node.op_type in FP32_OPS:
            out[node.op_type].append(node.name)
        elif any(i.startswith(NORMALISATION_PREFIXES) for i in node.input) or any(i in graph_inputs for i in node.input):
            out["normalisation"].append(node.name)
        elif any(i in inits and _is_positional(inits[i]) for i in node.input):
            out["positional"].append(node.name)
    return out


def convert_to_fp16(model: onnx.ModelProto) -> Fp16Result:
    """The fp16 variant of ``model`` (see the module docstring for what stays float32).

    Args:
        model: the verified fp32 graph (not modified).
    """
    from onnxruntime.transformers.float16 import DEFAULT_OP_BLOCK_LIST, convert_float_to_float16

    keep = float32_nodes(model)
    node_block = [n for reason in ("normalisation", "positional") for n in keep[reason]]
    converted = convert_float_to_float16(
        onnx.ModelProto.FromString(model.SerializeToString()), keep_io_types=True,
        op_block_list=sorted(set(DEFAULT_OP_BLOCK_LIST) | set(FP32_OPS)), node_block_list=node_block,
        disable_shape_infer=False)
    converted.ir_version = model.ir_version
    del converted.opset_import[:]
    converted.opset_import.extend(model.opset_import)
    return Fp16Result(converted, keep)
