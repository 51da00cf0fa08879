"""Resuming and extending an evaluation from its own ``vitac eval --out`` document.

A MuJoCo evaluation of 100 trials takes half an hour to hours here; an interrupted one, or one
to be extended from ``--trials 10`` to ``--trials 25``, should not run the trials it already
has. Trial seeds depend only on (base seed, object, index) (:mod:`~vitac.runtime.evaluation.seeds`)
and a trial's result only on its seed and the settings (:mod:`~vitac.runtime.evaluation.run`),
so a stored trial can stand for a rerun when

1. the settings that shape a trial are the same: ``seed``, ``policy``, ``image_size``,
   ``inference_latency_s``, ``max_duration_s``, ``controller`` and ``sim`` (not ``trials``,
   ``objects``, ``workers``, ``threads``, ``trial_timeout_s`` or ``episodes_dir``;
   onnxruntime's thread count can change the last float bits, see the run module);
2. the model is the same file: the document's ``model.sha256`` equals the model's SHA-256
   (a document written before the fingerprint was stored must name the same path; a warning
   says the contents could not be checked);
3. the libraries that compute a trial are the same versions (:func:`trial_environment`:
   MuJoCo and its OpenGL backend on that engine, onnxruntime for an ONNX policy; a document
   from before they were stored is accepted with a warning);
4. the stored trial's ``(object, index, seed)`` is one of the plan's.

A policy served over the network (``ws://``) cannot be fingerprinted: it is never resumed.

A document holding trials *outside* the plan (more trials, other objects) is refused rather
than overwritten with fewer: nothing a long run measured is dropped silently.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from importlib import metadata
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vitac.runtime.errors import InputError

__all__ = ["TRIAL_SETTINGS", "model_sha256", "trial_environment", "reusable_trials"]

log = logging.getLogger(__name__)

#: The EvalConfig fields that shape a trial's result (module docstring, rule 1).
TRIAL_SETTINGS = ("seed", "policy", "image_size", "inference_latency_s", "max_duration_s", "controller", "sim")


def model_sha256(path: str | Path) -> str:
    """``"sha256:<hex>"`` of a model file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return f"sha256:{digest.hexdigest()}"


def _version(*packages: str) -> str | None:
    for name in packages:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return None


def trial_environment(config: dict[str, Any]) -> dict[str, Any]:
    """The library versions that shape this evaluation's trials (module docstring, rule 3).

    ``mujoco`` and ``mujoco_gl`` (the backend its workers will render with) on the MuJoCo engine,
    ``onnxruntime`` for an ONNX policy; nothing for the geometric engine's expert.
    """
    env: dict[str, Any] = {}
    if (config.get("sim") or {}).get("engine") == "mujoco":
        env["mujoco"] = _version("mujoco")
        env["mujoco_gl"] = os.environ.get("MUJOCO_GL") or "egl"  # what mj.load_mujoco sets when unset
    if config.get("policy") == "onnx":
        env["onnxruntime"] = _version("onnxruntime", "onnxruntime-gpu")
    return env


def _read(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"--resume {path}", "a readable `vitac eval --out` JSON document", str(exc)) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("trials"), list) or not isinstance(doc.get("config"), dict):
        raise InputError(f"--resume {path}", "a `vitac eval --out` document with 'trials' and 'config'",
                         f"keys {sorted(doc) if isinstance(doc, dict) else type(doc).__name__}")
    return doc


def _check_model(path: Path, stored: dict[str, Any] | None, model: Path | None) -> None:
    from vitac.runtime.remote.address import is_remote_model

    if model is not None and is_remote_model(model):
        raise InputError(f"--resume {path}: model", "a model file (its SHA-256 is checked)",
                         f"a policy server {model} (its model cannot be fingerprinted: run without --resume)")
    if model is None or stored is None:
        if (model is None) != (stored is None):
            raise InputError(f"--resume {path}: model", str(model), str(stored and stored.get("path")))
        return
    digest = stored.get("sha256")
    if digest is not None:
        actual = model_sha256(model)
        if digest != actual:
            raise InputError(f"--resume {path}: model.sha256", f"{actual} (the file {model})", digest)
        return
    if Path(str(stored.get("path"))).resolve() != Path(model).resolve():
        raise InputError(f"--resume {path}: model.path", str(model), str(stored.get("path")))
    log.warning("%s stores no model fingerprint (written before it was kept): the model is matched by path "
                "only; its contents are not checked", path)


def reusable_trials(path: str | Path, config: dict[str, Any], model: Path | None,
                    plan: Sequence[tuple[str, int, int]]) -> list[dict[str, Any]]:
    """The trials of the document at ``path`` that this evaluation would rerun identically.

    Args:
        path: a ``vitac eval --out`` document (a missing file = nothing to reuse).
        config: this evaluation's ``EvalConfig.model_dump(mode="json")``.
        model: the resolved model file (None for the expert).
        plan: this evaluation's ``[(object, index, scene seed), ...]``.

    Returns:
        The stored trial dictionaries whose (object, index, seed) are in ``plan``.

    Raises:
        InputError: the file is unreadable or not an evaluation document; a trial-shaping
            setting or the model differs (the field, the stored and the current value are
            named); the document holds trials outside the plan.
    """
    path = Path(path)
    if not path.exists():
        return []
    doc = _read(path)
    stored = doc["config"]
    for key in TRIAL_SETTINGS:
        if stored.get(key) != config.get(key):
            raise InputError(f"--resume {path}: config.{key}", repr(config.get(key)), repr(stored.get(key)))
    _check_model(path, doc.get("model"), model)
    stored_env, current_env = doc.get("environment"), trial_environment(config)
    if stored_env is None:
        log.warning("%s stores no library versions (written before they were kept): not checked", path)
    else:
        for key, value in current_env.items():
            if stored_env.get(key) != value:
                raise InputError(f"--resume {path}: environment.{key}", repr(value), repr(stored_env.get(key)))
    wanted = {(o, int(i), int(s)) for o, i, s in plan}
    reused, outside = [], []
    for n, trial in enumerate(doc["trials"]):
        try:
            key = (str(trial["object"]), int(trial["index"]), int(trial["seed"]))
        except (KeyError, TypeError, ValueError):
            raise InputError(f"--resume {path}: trials[{n}]", "a trial with object, index and seed",
                             repr(trial)[:200]) from None
        if key in wanted:
            reused.append(trial)
        else:
            outside.append(key)
    if outside:
        shown = ", ".join(f"{o} #{i}" for o, i, _ in outside[:4]) + (" ..." if len(outside) > 4 else "")
        raise InputError(f"--resume {path}", "trials within this plan's objects and --trials (a document is "
                         "extended, never cut)", f"{len(outside)} trial(s) outside it: {shown}")
    return reused
