"""The outcome table of an evaluation: per object and overall, every class's rate with its Wilson interval."""
from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vitac.runtime.evaluation.outcome import OUTCOMES, TrialResult, outcome_table, wilson_interval

if TYPE_CHECKING:  # pragma: no cover - typing only
    from vitac.runtime.evaluation.config import EvalConfig

__all__ = ["evaluation_table", "evaluation_document", "model_document"]

log = logging.getLogger(__name__)


def _rates(summary: dict[str, Any]) -> dict[str, Any]:
    """Add ``<outcome>_rate`` and ``<outcome>_interval`` (Wilson 95 %) for every class."""
    n = summary["n"]
    out = dict(summary)
    for o in OUTCOMES:
        k = summary["counts"][o.value]
        out[f"{o.value}_rate"] = k / n if n else None
        out[f"{o.value}_interval"] = list(wilson_interval(k, n))
    return out


def evaluation_table(trials: Iterable[TrialResult | Mapping[str, Any]]) -> dict[str, Any]:
    """:func:`~vitac.runtime.evaluation.outcome.outcome_table` with every class's rate and Wilson interval.

    Returns:
        ``{"objects": {name: entry}, "groups": {"seen"/"unseen": entry}, "overall": entry}``
        (``groups`` empty unless both kinds of preset were run); an entry is the outcome-table summary
        (``n``, ``counts``, ``success_rate``, ``success_interval``, success time and completion
        ratio mean/sd) plus ``<class>_rate`` (a fraction) and ``<class>_interval`` ``[lo, hi]``
        for ``success``, ``robot_collision``, ``early_stopping``, ``over_tracing`` and
        ``object_dropping``.
    """
    table = outcome_table(trials)
    return {"objects": {k: _rates(v) for k, v in table["objects"].items()},
            "groups": {k: _rates(v) for k, v in table["groups"].items()}, "overall": _rates(table["overall"])}


def evaluation_document(trials: Sequence[Mapping[str, Any]], config: EvalConfig | None = None,
                        model: Path | None = None, model_doc: dict[str, Any] | None = None,
                        environment: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``--json`` document: ``{"objects", "groups", "overall", "trials", "config", "model"[, "environment"]}``.

    ``objects`` / ``groups`` / ``overall``: :func:`evaluation_table`; ``trials``: one dictionary per trial;
    ``config``: the evaluation settings; ``model``: ``model_doc``, else :func:`model_document` of
    ``model``; ``environment``: the library versions that shape a trial
    (:func:`~vitac.runtime.evaluation.resume.trial_environment`), when given.
    """
    table = evaluation_table(trials)
    doc = {"objects": table["objects"], "groups": table["groups"], "overall": table["overall"],
           "trials": [dict(t) for t in trials], "config": config.model_dump(mode="json") if config is not None else None,
           "model": model_doc if model_doc is not None else model_document(model)}
    if environment is not None:
        doc["environment"] = dict(environment)
    return doc


def model_document(model: Path | None) -> dict[str, Any] | None:
    """The model file, its SHA-256 (``sha256``, what ``vitac eval --resume`` checks) and its metadata's
    dataset fingerprint, state space, chunk size and rate, and the stop rule it carries when it carries
    one (``stop_rule``; the controller uses it unless ``--set`` overrides a field), None for the expert."""
    model_doc = None
    if model is not None:
        model_doc = {"path": str(model)}
        if Path(model).is_file():  # not a policy server's address
            from vitac.runtime.evaluation.resume import model_sha256

            model_doc["sha256"] = model_sha256(model)
        try:
            from vitac.runtime.policy import load_model_metadata

            meta, _ = load_model_metadata(model)
            for key in ("dataset_fingerprint", "state_space", "chunk_size", "fps"):
                if hasattr(meta, key):
                    model_doc[key] = getattr(meta, key)
            if getattr(meta, "stop_rule", None) is not None:
                model_doc["stop_rule"] = meta.stop_rule.model_dump(mode="json")
        except Exception as exc:  # the table is still valid without the model's description
            log.debug("model metadata not read: %s", exc)
    return model_doc
