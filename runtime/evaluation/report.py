"""The outcome table of recorded, labelled runs: what ``vitac report EPISODE_DIR`` tabulates.

On the real robot only the person watching knows how a trial ended; they label it through
the daemon (``PUT /v1/episodes/{id}/outcome``, stored by
:mod:`vitac.runtime.evaluation.outcome_label` as the episode's ``outcome_label``). Every
episode file of a directory is read and the labelled ones are tabulated with the same code as
``vitac eval`` (:func:`vitac.runtime.evaluation.table.evaluation_table`): success rate with
its Wilson 95 % interval, the failure counts, success time (mean ± sd) and completion ratio
(paper IV-D).

Which verdict counts, per file:

1. the person's ``outcome_label`` when there is one;
2. else, unless ``labels_only``, an outcome the recorder measured itself
   (``outcome.labelled`` true: the simulator's ground truth, e.g. ``vitac eval --episodes-dir``);
3. else the file is *unlabelled*: listed, counted and excluded.

Unreadable files (truncated, foreign) are listed with the reason and excluded. Success
time is the run's duration (the recorded ``duration_s``, else the episode's length). The
completion ratio is averaged over the trials that have one (a label may omit it); its
count is ``completion_ratio_n``. :func:`report_document` is the ``vitac report --json``
document: ``{"objects", "groups", "overall", "trials", "unlabelled", "unreadable", "sources", "directory"}``.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.episode.maintenance import list_episodes
from vitac.runtime.episode.reader import Episode
from vitac.runtime.errors import VitacError
from vitac.runtime.evaluation.outcome import Outcome, group_members
from vitac.runtime.evaluation.outcome_label import read_outcome_label
from vitac.runtime.evaluation.table import evaluation_table

__all__ = ["collect_trials", "report_document"]


def _verdict(path: Path, labels_only: bool) -> tuple[dict[str, Any] | None, str, dict[str, Any]]:
    """(verdict, source, info) of one file; verdict None = unlabelled. EpisodeError when unreadable."""
    with Episode.open(path) as ep:
        recorded = dict(ep.outcome or {})
        info = {"object": ep.meta.object, "duration_s": ep.duration_s, "sim": bool(ep.meta.sim)}
    label = read_outcome_label(path)
    if label is not None and label.get("outcome") is not None:
        return label, "label", {**info, "recorded": recorded}
    if not labels_only and recorded.get("labelled") and recorded.get("outcome") is not None:
        return recorded, "recorded", {**info, "recorded": recorded}
    return None, "unlabelled", {**info, "recorded": recorded}


def collect_trials(directory: str | Path, labels_only: bool = False) -> dict[str, Any]:
    """The labelled trials of ``directory`` and what was left out.

    Returns:
        ``{"trials": [trial dict + "episode", "source"], "unlabelled": [path],
        "unreadable": [{"path", "reason"}]}``; a trial's ``completion_ratio`` is None when the
        label gives none.

    Raises:
        EpisodeError: ``directory`` is not a directory.
    """
    trials: list[dict[str, Any]] = []
    unlabelled: list[str] = []
    unreadable: list[dict[str, str]] = []
    for index, path in enumerate(list_episodes(directory)):
        try:
            verdict, source, info = _verdict(path, labels_only)
            if verdict is None:
                unlabelled.append(str(path))
                continue
            outcome = Outcome(verdict["outcome"])
        except (VitacError, ValueError, KeyError) as exc:
            unreadable.append({"path": str(path), "reason": str(exc)})
            continue
        recorded = info["recorded"]
        ratio = verdict.get("completion_ratio")
        if ratio is None and source == "label":
            ratio = recorded.get("completion_ratio")  # the recorder's measurement, when it had one
        duration = recorded.get("duration_s")
        duration = float(duration) if duration is not None else float(info["duration_s"])
        trials.append({"object": str(verdict.get("object") or info["object"]), "seed": int(index),
                       "outcome": outcome.value,
                       "completion_ratio": None if ratio is None else float(np.clip(float(ratio), 0.0, 1.0)),
                       "success_time_s": duration if outcome is Outcome.SUCCESS else None,
                       "duration_s": duration, "reason": str(verdict.get("notes") or recorded.get("stop_reason") or ""),
                       "episode": str(path), "source": source,
                       "labelled_by": verdict.get("labelled_by") if source == "label" else None})
    return {"trials": trials, "unlabelled": unlabelled, "unreadable": unreadable}


def _completion_stats(trials: Sequence[dict[str, Any]]) -> dict[str, Any]:
    ratios = np.array([t["completion_ratio"] for t in trials if t["completion_ratio"] is not None], float)
    return {"completion_ratio_mean": float(ratios.mean()) if ratios.size else None,
            "completion_ratio_sd": float(ratios.std(ddof=1)) if ratios.size > 1 else (0.0 if ratios.size else None),
            "completion_ratio_n": int(ratios.size)}


def report_document(directory: str | Path, labels_only: bool = False) -> dict[str, Any]:
    """The ``--json`` document of ``directory`` (module docstring)."""
    found = collect_trials(directory, labels_only)
    trials = found["trials"]
    # counts, rates and times from the shared table code; completion only over known ratios
    table = evaluation_table([{**t, "completion_ratio": 0.0 if t["completion_ratio"] is None
                               else t["completion_ratio"]} for t in trials])
    for name, entry in table["objects"].items():
        entry.update(_completion_stats([t for t in trials if t["object"] == name]))
    members = group_members()
    for name, entry in table["groups"].items():
        entry.update(_completion_stats([t for t in trials if t["object"] in members[name]]))
    table["overall"].update(_completion_stats(trials))
    sources = {s: sum(t["source"] == s for t in trials) for s in ("label", "recorded")}
    sources["unlabelled"], sources["unreadable"] = len(found["unlabelled"]), len(found["unreadable"])
    return {"objects": table["objects"], "groups": table["groups"], "overall": table["overall"], "trials": trials,
            "unlabelled": found["unlabelled"], "unreadable": found["unreadable"], "sources": sources,
            "directory": str(directory)}
