"""Build the ``vitac_metadata`` document of an export from a checkpoint's configs and stats.

The document (schema in :mod:`vitac.runtime.model_metadata`) is what the runtime reads
instead of guessing: fps, chunk size, state space and element names, per-camera
preprocessing, the normalisation statistics baked into the graph, the policy and training
configs, dataset fingerprint, code version (package + git commit) and export options.
"""
from __future__ import annotations

import datetime as _dt
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from vitac import __version__
from vitac.runtime.model_metadata import CAMERA_NAMES, CodeVersion, ExportInfo, ModelMetadata, NormalisationStats
from vitac.runtime.spaces import element_names

__all__ = ["code_version", "build_metadata", "attach_metadata"]

_REPO = Path(__file__).resolve().parents[1]


def code_version() -> CodeVersion:
    """Package version, and the git commit and dirty flag when running from a checkout."""
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(_REPO), *args], capture_output=True, text=True, timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    dirty = None
    if commit:
        status = git("status", "--porcelain", "--untracked-files=no")
        dirty = bool(status) if status is not None else None
    return CodeVersion(vitac=__version__, git_commit=commit, git_dirty=dirty)


def _as_list(x: Any) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=np.float64).reshape(-1)]


def build_metadata(*, policy_config: dict[str, Any], train_config: dict[str, Any],
                   preprocessing: dict[str, dict[str, Any]], stats: dict[str, np.ndarray],
                   precision: str, opset: int, ir_version: int, source: str | None,
                   dataset_fingerprint: str | None, exporter: str, torch_version: str | None,
                   verification: dict[str, Any] | None = None, batch: str | int = "dynamic",
                   quantization: Any = None) -> ModelMetadata:
    """The validated metadata document of one export.

    Args:
        policy_config: ``PolicyConfig.model_dump()`` (state space, chunk size, fps, input sizes...).
        train_config: ``TrainConfig.model_dump()`` ({} when the checkpoint has none).
        preprocessing: camera -> ``ImagePreprocessing.model_dump()``; its ``size`` (width,
            height) [px] is the graph's image input size (twice as wide with ``start_frame``).
        stats: ``state_mean``, ``state_std``, ``action_mean``, ``action_std`` (16,) raw units,
            exactly the values the graph uses.
        precision: ``fp32`` | ``fp16`` | ``int8``.
        opset, ir_version: what the file declares.
        source: the checkpoint path.
        dataset_fingerprint: the training episode set's hash, if the checkpoint records it.
        exporter: ``torchscript`` or ``dynamo``.
        verification: the export check's error report.
        quantization: int8 only: the ``QuantizationInfo`` of :func:`vitac.export.quantize.quantization_info`.

    Raises:
        pydantic.ValidationError: an inconsistent document (a bug in the exporter).
    """
    state_space = policy_config.get("state_space", "cartesian")
    names = list(element_names(state_space))
    cameras = {}
    for cam in CAMERA_NAMES:
        pre = dict(preprocessing[cam])
        width, height = (int(v) for v in pre["size"])
        pre["size"] = [width, height]
        if pre.get("crop") is not None:
            pre["crop"] = [int(v) for v in pre["crop"]]
        if pre.get("start_frame"):  # the graph takes the run's first frame beside the current one
            width *= 2
        else:  # the paper's one frame: written as before, so a runtime older than the key still reads it
            pre.pop("start_frame", None)
        cameras[cam] = {"preprocessing": pre, "height": height, "width": width}
    return ModelMetadata(
        fps=float(policy_config.get("fps", 30.0)),
        chunk_size=int(policy_config["chunk_size"]),
        state_space=state_space,
        state_names=names,
        action_names=names,
        cameras=cameras,
        normalisation=NormalisationStats(**{k: _as_list(stats[k]) for k in
                                            ("state_mean", "state_std", "action_mean", "action_std")}),
        policy_config=policy_config,
        train_config=train_config,
        dataset_fingerprint=dataset_fingerprint,
        code_version=code_version(),
        export=ExportInfo(precision=precision, opset=opset, ir_version=ir_version, batch=batch,
                          created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                          source=source, exporter=exporter, torch=torch_version, verification=verification,
                          quantization=quantization),
    )


def attach_metadata(model: Any, metadata: ModelMetadata) -> None:
    """Write ``metadata`` into an ``onnx.ModelProto``'s ``metadata_props`` (replacing ours)."""
    from vitac.runtime.model_metadata import metadata_props

    props = metadata_props(metadata)
    keep = [(p.key, p.value) for p in model.metadata_props if p.key not in props]
    del model.metadata_props[:]
    for key, value in keep + list(props.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
