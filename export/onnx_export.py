"""Trace an :class:`~vitac.export.wrapper.InferenceWrapper` into one ONNX ``ModelProto``.

Choices (docs/onnx-contract.md has the reasons):

- opset :data:`OPSET` (17) and IR version :data:`IR_VERSION` (8): the onnxruntime builds
  NVIDIA ships for JetPack 6 (1.16-1.18) read IR <= 9 and opset <= 19/20; opset 17 is
  the first with a ``LayerNormalization`` op (one fused node per transformer norm, which
  TensorRT and onnxruntime both fuse) and IR 8 is the lowest IR that carries opset 17.
  torch writes a newer IR than needed, so the file's IR version is set down explicitly
  (legal: nothing in the graph needs IR 9+ features) and checked.
- the TorchScript exporter (``dynamo=False``): on this model it gives a clean,
  constant-folded graph with named scopes (which the fp16 block list uses) and exports in
  seconds; the dynamo exporter works too (``exporter="dynamo"``) and is kept selectable.
- dynamic batch (``B`` symbolic on every input/output); all other dimensions static.
- one file: weights are embedded (no external-data sidecar); a graph over 2 GB (the
  protobuf limit) is refused with a clear message.
"""
from __future__ import annotations

import contextlib
import io
import logging
import sys
import warnings
from typing import Literal

import onnx
import torch

from vitac.runtime.errors import ModelError

__all__ = ["OPSET", "IR_VERSION", "INPUT_NAMES", "OUTPUT_NAMES", "export_onnx"]

_log = logging.getLogger(__name__)

OPSET = 17
IR_VERSION = 8
INPUT_NAMES = ("state", "top", "tactile")
OUTPUT_NAMES = ("actions", "completion")
_TWO_GB = 2 * 1024 ** 3
#: Loggers of the exporters' passes, quietened to warnings (their INFO lines drown the progress display).
_NOISY_LOGGERS = ("onnx_ir", "onnxscript", "torch.onnx", "torch._dynamo", "torch.export", "torch._export",
                  "torch.fx.experimental.symbolic_shapes", "torch._guards")


@contextlib.contextmanager
def _quiet_exporter():
    """Exporter chatter off stdout (``--json`` documents stay clean) and below ERROR level."""
    saved = {name: logging.getLogger(name).level for name in _NOISY_LOGGERS}
    for name in _NOISY_LOGGERS:
        logging.getLogger(name).setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(sys.stderr), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings about python-constant shapes are expected
            yield
    finally:
        for name, level in saved.items():
            logging.getLogger(name).setLevel(level)


def _set_batch_dim_name(model: onnx.ModelProto) -> None:
    """Name the dynamic batch dimension ``batch`` on every graph input and output."""
    for value in list(model.graph.input) + list(model.graph.output):
        dim = value.type.tensor_type.shape.dim[0]
        if not dim.dim_value:
            dim.dim_param = "batch"


def export_onnx(wrapper: torch.nn.Module, example: tuple[torch.Tensor, torch.Tensor, torch.Tensor], *,
                exporter: Literal["torchscript", "dynamo"] = "torchscript",
                opset: int = OPSET, ir_version: int = IR_VERSION) -> onnx.ModelProto:
    """Export ``wrapper`` (raw-units I/O) to an in-memory ONNX model, checked.

    Args:
        wrapper: the module to export, in eval mode.
        example: ``(state (B, 16) float32, top (B, H, W, 3) uint8, tactile (B, H, W, 3) uint8)``.
        exporter: ``torchscript`` (``dynamo=False``) or ``dynamo``.
        opset: default-domain opset.
        ir_version: the IR version written into the file.

    Raises:
        ModelError: the exporter fails, the graph is over 2 GB, or the checker rejects it.
    """
    wrapper = wrapper.eval()
    dynamic = {n: {0: "batch"} for n in INPUT_NAMES + OUTPUT_NAMES}
    buf = io.BytesIO()
    with torch.no_grad(), _quiet_exporter():
        try:
            if exporter == "torchscript":
                torch.onnx.export(wrapper, example, buf, input_names=list(INPUT_NAMES),
                                  output_names=list(OUTPUT_NAMES), dynamic_axes=dynamic, opset_version=opset,
                                  do_constant_folding=True, dynamo=False)
                model = onnx.load_model_from_string(buf.getvalue())
            else:
                program = torch.onnx.export(wrapper, example, input_names=list(INPUT_NAMES),
                                            output_names=list(OUTPUT_NAMES),
                                            dynamic_shapes={"state": {0: torch.export.Dim("batch")},
                                                            "top": {0: torch.export.Dim("batch")},
                                                            "tactile": {0: torch.export.Dim("batch")}},
                                            opset_version=opset, dynamo=True, optimize=True, verbose=False)
                model = program.model_proto
        except Exception as exc:
            raise ModelError(f"torch.onnx.export ({exporter}) failed: {type(exc).__name__}: {exc}") from exc
    if model.ByteSize() >= _TWO_GB:
        raise ModelError(f"exported graph is {model.ByteSize() / 1e9:.2f} GB, over the 2 GB protobuf limit "
                         f"of a single-file ONNX model")
    opsets = {o.domain: o.version for o in model.opset_import}
    if opsets.get("", opsets.get("ai.onnx")) != opset:
        raise ModelError(f"exporter wrote opset {opsets}, expected {opset}")
    if model.ir_version < ir_version:
        raise ModelError(f"exporter wrote IR {model.ir_version}, below the {ir_version} asked for")
    model.ir_version = ir_version
    _set_batch_dim_name(model)
    model.producer_name, model.producer_version = "vitac-tracing", torch.__version__
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception as exc:
        raise ModelError(f"exported graph fails the ONNX checker at IR {ir_version}/opset {opset}: {exc}") from exc
    return model
