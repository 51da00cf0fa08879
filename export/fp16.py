"""The half-precision variant of an exported graph, for GPU providers (CUDA, TensorRT).

Weights and most compute become float16; the graph's inputs and outputs keep their types
(``state`` float32, ``top``/``tactile`` uint8, ``actions``/``completion`` float32), so the
runtime feeds an fp16 file exactly like an fp32 one. Kept in float32 (issue 5):

- the input normalisation (uint8 -> float, ``/255``, ImageNet mean/std; state
  ``(s - mean) / std``) and the action de-normalisation, *and the raw values around them*:
  a TCP position of 0.35 m has a float16 resolution of 0.24 mm, so neither the ``state``
  input nor the ``actions`` output may pass through float16;
- the positional encodings (the constant-folded sinusoidal/learned tables added to queries
  and keys);
- ``LayerNormalization`` and ``Softmax`` (variance and exponent sums lose precision or
  overflow in float16), and the ops onnxruntime's converter never converts.

This is our own pass rather than ``onnxruntime.transformers.float16``: that converter, with
``keep_io_types``, casts the float32 ``state`` input to float16 *before* the float32
normalisation nodes (and the de-normalised actions back through float16 before the output),
quantising exactly the raw values that must stay float32, and leaves the graph unsorted.
Here each node is assigned a precision, float initializers read only by float16 nodes are
converted, and a ``Cast`` is inserted on every float tensor that crosses between the two.

On a CPU the fp16 file runs (the export check does) but is not faster: onnxruntime's CPU
provider computes most fp16 ops through float32. It is meant for GPUs.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from vitac.export.wrapper import NORMALISATION_SCOPE

__all__ = ["FP32_OPS", "NORMALISATION_PREFIXES", "Fp16Result", "float32_nodes", "convert_to_fp16"]

#: Op types kept float32: precision-critical ones, and those onnxruntime's converter never converts.
FP32_OPS = ("LayerNormalization", "Softmax")
_NEVER_FP16 = ("Range", "CumSum", "Min", "Max", "Upsample", "TopK", "NonMaxSuppression", "RoiAlign",
               "RandomUniformLike", "RandomNormalLike", "If", "Loop", "Scan")
#: Initializer name prefixes of the wrapper's normalisation buffers (vitac.export.wrapper).
NORMALISATION_PREFIXES = tuple(f"{scope}." for scope in NORMALISATION_SCOPE)
_F32, _F16 = TensorProto.FLOAT, TensorProto.FLOAT16


@dataclasses.dataclass
class Fp16Result:
    """The converted model, what stayed float32 (node names by reason), and the casts inserted."""

    model: onnx.ModelProto
    kept_float32: dict[str, list[str]]
    casts: int


def _is_positional(init: onnx.TensorProto) -> bool:
    """A constant-folded position table: float, ``(1, S, D)``, not a named parameter."""
    return (init.data_type == _F32 and len(init.dims) == 3 and init.dims[0] == 1
            and init.dims[1] > 1 and not init.name.startswith("model."))


def float32_nodes(model: onnx.ModelProto) -> dict[str, list[str]]:
    """Names of the nodes that must stay float32, grouped by reason.

    Reasons: ``normalisation`` (nodes reading the wrapper's normalisation buffers or a graph
    input, and the nodes producing a graph output), ``positional`` (nodes adding a position
    table), and one key per op type in :data:`FP32_OPS`.
    """
    inits = {i.name: i for i in model.graph.initializer}
    graph_io = {i.name for i in model.graph.input} | {o.name for o in model.graph.output}
    out: dict[str, list[str]] = {"normalisation": [], "positional": [], **{op: [] for op in FP32_OPS}}
    for node in model.graph.node:
        if node.op_type in FP32_OPS:
            out[node.op_type].append(node.name)
        elif (any(i.startswith(NORMALISATION_PREFIXES) for i in node.input)
              or any(v in graph_io for v in list(node.input) + list(node.output))):
            out["normalisation"].append(node.name)
        elif any(i in inits and _is_positional(inits[i]) for i in node.input):
            out["positional"].append(node.name)
    return out


def _float_values(model: onnx.ModelProto) -> set[str]:
    """Names of every float32 tensor of the graph (after shape inference)."""
    inferred = onnx.shape_inference.infer_shapes(model)
    values = list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output)
    names = {v.name for v in values if v.type.tensor_type.elem_type == _F32}
    return names | {i.name for i in model.graph.initializer if i.data_type == _F32}


def convert_to_fp16(model: onnx.ModelProto) -> Fp16Result:
    """The fp16 variant of ``model`` (see the module docstring for what stays float32).

    Args:
        model: the verified fp32 graph (not modified).
    """
    model = onnx.ModelProto.FromString(model.SerializeToString())
    graph = model.graph
    keep = float32_nodes(model)
    kept = {n for names in keep.values() for n in names}
    kept |= {n.name for n in graph.node if n.op_type in _NEVER_FP16}
    floats = _float_values(model)
    half = {n.name for n in graph.node if n.name not in kept}

    # float initializers: fp16 if every reader is fp16; a copy for the fp16 readers otherwise
    readers: dict[str, set[bool]] = {}
    for node in graph.node:
        for i in node.input:
            readers.setdefault(i, set()).add(node.name in half)
    init_half: dict[str, str] = {}  # fp32 initializer name -> its fp16 name
    for init in list(graph.initializer):
        if init.data_type != _F32 or True not in readers.get(init.name, set()):
            continue
        arr = numpy_helper.to_array(init).astype(np.float16)
        if readers[init.name] == {True}:
            init.CopyFrom(numpy_helper.from_array(arr, init.name))
            init_half[init.name] = init.name
        else:
            name = f"{init.name}__fp16"
            graph.initializer.append(numpy_helper.from_array(arr, name))
            init_half[init.name] = name
    converted_inits = set(init_half.values())

    producer_half: dict[str, bool] = {i.name: False for i in graph.input}
    producer_half.update({i.name: i.name in converted_inits for i in graph.initializer})
    for node in graph.node:
        for o in node.output:
            producer_half[o] = node.name in half
    new_nodes, casts, cast_cache = [], 0, {}
    for node in graph.node:
        is_half = node.name in half
        for k, name in enumerate(node.input):
            if not name:
                continue
            if is_half and name in init_half:
                node.input[k] = init_half[name]
                continue
            if name not in floats or name in converted_inits or producer_half.get(name, False) == is_half:
                continue
            key = (name, is_half)
            if key not in cast_cache:
                out = f"{name}__to_{'fp16' if is_half else 'fp32'}"
                new_nodes.append(helper.make_node("Cast", [name], [out], name=f"cast_{out}",
                                                  to=_F16 if is_half else _F32))
                cast_cache[key] = out
                casts += 1
            node.input[k] = cast_cache[key]
        if is_half:
            for attr in node.attribute:
                if node.op_type == "Cast" and attr.name == "to" and attr.i == _F32:
                    attr.i = _F16
                elif attr.type == onnx.AttributeProto.TENSOR and attr.t.data_type == _F32:
                    attr.t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(attr.t).astype(np.float16),
                                                            attr.t.name))
        new_nodes.append(node)
    for out in graph.output:  # a graph output produced in fp16 gets a final cast back to float32
        if out.type.tensor_type.elem_type == _F32 and producer_half.get(out.name):
            inner = f"{out.name}__fp16"
            for node in new_nodes:
                node.output[:] = [inner if o == out.name else o for o in node.output]
                node.input[:] = [inner if i == out.name else i for i in node.input]
            new_nodes.append(helper.make_node("Cast", [inner], [out.name], name=f"cast_{out.name}_to_fp32", to=_F32))
            casts += 1
    del graph.node[:]
    graph.node.extend(new_nodes)
    del graph.value_info[:]  # stale float32 annotations; onnxruntime re-infers
    return Fp16Result(model, keep, casts)
