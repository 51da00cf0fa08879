"""Checkpoints: a directory with safetensors weights, one JSON document, and the resume state.

Layout of ``RUN/checkpoints/<name>/`` (``best`` = lowest validation loss, as the paper;
``last`` = most recent)::

    model.safetensors     the ViTacACT state dict (float32)
    checkpoint.json       {"format": "vitac-checkpoint", "version": 1, "policy": PolicyConfig,
                           "stats": NormalisationStats, "preprocessing": {camera: ImagePreprocessing dict},
                           "train_config": TrainConfig, "dataset_fingerprint": str, "epoch", "step",
                           "val_loss", "code_version", "backbone_init", "state_names", "created"}
    training_state.pt     optimiser, scheduler and RNG state (resume only; optional)

A checkpoint is written under a temporary name and renamed into place, so a crash never
leaves a half-written one. :func:`load_checkpoint` refuses a checkpoint whose config or
weights do not match this code, saying exactly which keys differ.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from vitac.runtime.errors import VitacError
from vitac.train.configuration import PolicyConfig
from vitac.train.model import ViTacACT
from vitac.train.normalisation import NormalisationStats

__all__ = ["CHECKPOINT_VERSION", "CheckpointError", "config_differences", "load_checkpoint", "load_training_state",
           "read_checkpoint_json", "save_checkpoint"]

CHECKPOINT_FORMAT = "vitac-checkpoint"
CHECKPOINT_VERSION = 1
WEIGHTS = "model.safetensors"
DOCUMENT = "checkpoint.json"
TRAINING_STATE = "training_state.pt"


class CheckpointError(VitacError):
    """A checkpoint is missing, foreign, or does not match the code or the expected config.

    Attributes:
        path: the checkpoint directory.
        reason: what is wrong.
        differences: the differing keys (config fields or tensor names), if that is the problem.
    """

    def __init__(self, path: str | Path, reason: str, differences: list[str] | None = None):
        self.path, self.reason, self.differences = Path(path), reason, list(differences or [])
        super().__init__(f"checkpoint {str(path)!r}: {reason}")


def _code_version() -> str:
    try:
        from vitac import __version__

        return str(__version__)
    except ImportError:  # pragma: no cover - vitac always has one
        return "unknown"


def config_differences(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested dicts, as ``key: a -> b``."""
    out = []
    for key in sorted(set(a) | set(b)):
        name = f"{prefix}{key}"
        if key not in a:
            out.append(f"{name}: <absent> -> {b[key]!r}")
        elif key not in b:
            out.append(f"{name}: {a[key]!r} -> <absent>")
        elif isinstance(a[key], dict) and isinstance(b[key], dict):
            out.extend(config_differences(a[key], b[key], name + "."))
        elif _norm(a[key]) != _norm(b[key]):
            out.append(f"{name}: {a[key]!r} -> {b[key]!r}")
    return out


def _norm(v: Any) -> Any:
    return [_norm(x) for x in v] if isinstance(v, (list, tuple)) else v


def save_checkpoint(directory: str | Path, model: ViTacACT, stats: NormalisationStats, *,
                    preprocessing: dict[str, dict[str, Any]], train_config: dict[str, Any] | None = None,
                    dataset_fingerprint: str = "", epoch: int = 0, step: int = 0,
                    val_loss: float | None = None, backbone_init: str = "random",
                    training_state: dict[str, Any] | None = None) -> Path:
    """Write a checkpoint directory atomically (replacing one of the same name); returns its path.

    Args:
        directory: target directory (``RUN/checkpoints/best``).
        model: the (unwrapped) model.
        stats: normalisation statistics of the training split.
        preprocessing: camera -> ImagePreprocessing ``model_dump()``.
        train_config: the TrainConfig ``model_dump(mode="json")``.
        dataset_fingerprint: :func:`vitac.train.dataset.dataset_fingerprint` of the data.
        epoch, step: progress when written; val_loss: validation loss then (None = not run).
        backbone_init: ``imagenet:<file>`` or ``random``.
        training_state: optimiser/scheduler/RNG state for resume (torch-saved).
    """
    from vitac.runtime.spaces import element_names

    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.tmp-", dir=directory.parent))
    try:
        state = {k: v.detach().to("cpu", torch.float32 if v.is_floating_point() else v.dtype).contiguous()
                 for k, v in model.state_dict().items()}
        save_file(state, str(tmp / WEIGHTS), metadata={"format": "pt", "vitac": CHECKPOINT_FORMAT})
        policy = model.config
        doc = {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "policy": policy.model_dump(mode="json"), "stats": stats.to_dict(),
            "preprocessing": preprocessing, "train_config": train_config or {},
            "dataset_fingerprint": dataset_fingerprint, "epoch": int(epoch), "step": int(step),
            "val_loss": None if val_loss is None else float(val_loss), "backbone_init": backbone_init,
            "state_names": list(element_names(policy.state_space)), "code_version": _code_version(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        (tmp / DOCUMENT).write_text(json.dumps(doc, indent=2))
        if training_state is not None:
            torch.save(training_state, tmp / TRAINING_STATE)
        old = None
        if directory.exists():
            old = directory.with_name(f".{directory.name}.old-{os.getpid()}")
            os.replace(directory, old)
        os.replace(tmp, directory)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def read_checkpoint_json(path: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON document, validated for format and version.

    Raises:
        CheckpointError: missing directory/file, not JSON, foreign format, unknown version.
    """
    path = Path(path)
    doc_path = path / DOCUMENT
    if not path.is_dir() or not doc_path.is_file() or not (path / WEIGHTS).is_file():
        raise CheckpointError(path, f"expected a directory with {WEIGHTS} and {DOCUMENT}")
    try:
        doc = json.loads(doc_path.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(path, f"{DOCUMENT} is not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(path, f"{DOCUMENT} is not a {CHECKPOINT_FORMAT} document")
    if doc.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(path, f"checkpoint version {doc.get('version')!r}; this code reads {CHECKPOINT_VERSION}")
    return doc


#: PolicyConfig fields added after checkpoints were first written, with the value that means what the
#: code did before them: a checkpoint without the key loads with that value.
ADDED_POLICY_FIELDS: dict[str, Any] = {"top_start_frame": False}


def _policy_config(path: Path, data: dict[str, Any]) -> PolicyConfig:
    known = set(PolicyConfig.model_fields)
    data = {**{k: v for k, v in ADDED_POLICY_FIELDS.items() if k not in data}, **data}
    unknown, missing = sorted(set(data) - known), sorted(known - set(data))
    if unknown or missing:
        diffs = [f"policy.{k}: in checkpoint, unknown to this code" for k in unknown] + \
                [f"policy.{k}: expected by this code, absent from checkpoint" for k in missing]
        raise CheckpointError(path, "policy config does not match this code: " + "; ".join(diffs), diffs)
    try:
        return PolicyConfig.model_validate(data)
    except Exception as exc:  # pydantic ValidationError
        raise CheckpointError(path, f"policy config is invalid for this code: {exc}") from None


def load_checkpoint(path: str | Path, expected: PolicyConfig | None = None, device: str | torch.device = "cpu"
                    ) -> tuple[ViTacACT, PolicyConfig, NormalisationStats, dict[str, Any]]:
    """Load a checkpoint directory.

    Args:
        path: the checkpoint directory (``RUN/checkpoints/best``).
        expected: if given, the policy config the caller expects; any difference is an error.
        device: where the model goes.

    Returns:
        ``(model, policy_config, stats, extra)``: the model in eval mode; ``extra`` has
        ``preprocessing`` (camera -> ImagePreprocessing dict), ``dataset_fingerprint``,
        ``train_config`` (dict), ``epoch``, ``step``, ``val_loss``, ``backbone_init``,
        ``state_names``, ``code_version``, ``created``, ``path``.

    Raises:
        CheckpointError: missing or foreign files; a policy config with keys this code does
            not know or lacks; weights whose names or shapes differ from the model the
            config builds; a difference from ``expected``. The message names the keys.
    """
    path = Path(path)
    doc = read_checkpoint_json(path)
    config = _policy_config(path, doc.get("policy") or {})
    if expected is not None:
        diffs = config_differences(expected.model_dump(mode="json"), config.model_dump(mode="json"), "policy.")
        if diffs:
            raise CheckpointError(path, "policy config differs from the expected one (expected -> checkpoint): "
                                  + "; ".join(diffs), diffs)
    stats = NormalisationStats.from_dict(doc.get("stats") or {}, file=str(path / DOCUMENT))
    model = ViTacACT(config)
    weights = load_file(str(path / WEIGHTS))
    own = model.state_dict()
    missing, unexpected = sorted(set(own) - set(weights)), sorted(set(weights) - set(own))
    shapes = sorted(f"{k} {tuple(weights[k].shape)} vs {tuple(own[k].shape)}" for k in set(own) & set(weights)
                    if tuple(weights[k].shape) != tuple(own[k].shape))
    if missing or unexpected or shapes:
        diffs = [f"missing tensor {k}" for k in missing] + [f"unexpected tensor {k}" for k in unexpected] + \
                [f"shape of {s}" for s in shapes]
        raise CheckpointError(path, f"weights do not match the model built from its config ({len(diffs)} "
                              f"differences): " + "; ".join(diffs[:10]) + ("; ..." if len(diffs) > 10 else ""), diffs)
    model.load_state_dict(weights, strict=True)
    model.to(device).eval()
    extra = {k: doc.get(k) for k in ("preprocessing", "dataset_fingerprint", "train_config", "epoch", "step",
                                     "val_loss", "backbone_init", "state_names", "code_version", "created")}
    extra["path"] = str(path)
    return model, config, stats, extra


def load_training_state(path: str | Path) -> dict[str, Any] | None:
    """The resume state of a checkpoint directory, or None if it has none.

    Unpickled with ``weights_only=False`` (it holds Python and NumPy RNG states): only resume
    from run directories you wrote. The weights themselves are safetensors, never pickled.
    """
    f = Path(path) / TRAINING_STATE
    return torch.load(f, map_location="cpu", weights_only=False) if f.is_file() else None
