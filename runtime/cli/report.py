"""``vitac report EPISODE_DIR``: the paper's outcome table from recorded, labelled runs.

On the real robot only the person watching knows how a trial ended; they label it through
the daemon (``PUT /v1/episodes/{id}/outcome``, stored by :mod:`vitac.runtime.episode_label`
as the episode's ``outcome_label``). This command reads every episode file of a directory
and tabulates the labelled ones with the same code as ``vitac eval``
(:func:`vitac.runtime.evaluation.evaluation_table`): success rate with its Wilson 95 %
interval, the failure counts, success time (mean ± sd) and completion ratio (paper IV-D).

Which verdict counts, per file:

1. the person's ``outcome_label`` when there is one;
2. else, unless ``--labels-only``, an outcome the recorder measured itself
   (``outcome.labelled`` true: the simulator's ground truth, e.g. ``vitac eval --episodes-dir``);
3. else the file is *unlabelled*: listed, counted and excluded.

Unreadable files (truncated, foreign) are listed with the reason and excluded. Success
time is the run's duration (the recorded ``duration_s``, else the episode's length). The
completion ratio is averaged over the trials that have one (a label may omit it); its
count is ``completion_ratio_n``. ``--json`` prints one document:
``{"objects", "overall", "trials", "unlabelled", "unreadable", "sources", "directory"}``.
Exit status 1 when no file is labelled.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["add_arguments", "run", "collect_trials", "report_document"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", type=Path, help="directory of episode files (*.hdf5)")
    parser.add_argument("--labels-only", action="store_true",
                        help="count only a person's outcome labels, not outcomes the recorder measured (sim)")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    parser.add_argument("--plot", type=Path, default=None, help="write the figure (paper Fig. 6) to this file")


def _verdict(path: Path, labels_only: bool) -> tuple[dict[str, Any] | None, str, dict[str, Any]]:
    """(verdict, source, info) of one file; verdict None = unlabelled. EpisodeError when unreadable."""
    from vitac.runtime.episode import Episode
    from vitac.runtime.episode_label import read_outcome_label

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
    from vitac.runtime.episode import list_episodes
    from vitac.runtime.errors import VitacError
    from vitac.runtime.outcome import Outcome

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
    from vitac.runtime.evaluation import evaluation_table

    found = collect_trials(directory, labels_only)
    trials = found["trials"]
    # counts, rates and times from the shared table code; completion only over known ratios
    table = evaluation_table([{**t, "completion_ratio": 0.0 if t["completion_ratio"] is None
                               else t["completion_ratio"]} for t in trials])
    for name, entry in table["objects"].items():
        entry.update(_completion_stats([t for t in trials if t["object"] == name]))
    table["overall"].update(_completion_stats(trials))
    sources = {s: sum(t["source"] == s for t in trials) for s in ("label", "recorded")}
    sources["unlabelled"], sources["unreadable"] = len(found["unlabelled"]), len(found["unreadable"])
    return {"objects": table["objects"], "overall": table["overall"], "trials": trials,
            "unlabelled": found["unlabelled"], "unreadable": found["unreadable"], "sources": sources,
            "directory": str(directory)}


def run(args: argparse.Namespace) -> int:
    """Print the table of ``args.directory`` (or its JSON); 1 when nothing is labelled."""
    from vitac.runtime.outcome import format_outcome_table

    doc = report_document(args.directory, args.labels_only)
    n = doc["overall"]["n"]
    if args.plot is not None and n:
        from vitac.runtime.eval_plot import groups_from_table, plot_outcomes

        plot_outcomes(groups_from_table(doc), args.plot, title=f"{args.directory}: {n} labelled trials")
    if args.json:
        print(json.dumps(doc))
        return 0 if n else 1
    s = doc["sources"]
    print(f"{args.directory}: {n} labelled trials ({s['label']} labelled by a person, {s['recorded']} "
          f"measured by the recorder); {s['unlabelled']} unlabelled and {s['unreadable']} unreadable excluded")
    if n:
        print(format_outcome_table(doc))
        missing = doc["overall"]["n"] - doc["overall"]["completion_ratio_n"]
        if missing:
            print(f"(completion ratio over {doc['overall']['completion_ratio_n']} trials; {missing} labels give none)")
    for path in doc["unlabelled"]:
        print(f"  unlabelled: {path}")
    for bad in doc["unreadable"]:
        print(f"  unreadable: {bad['path']}: {bad['reason']}")
    if not n:
        print("no labelled episodes: label each run's outcome through the API "
              "(PUT /v1/episodes/{id}/outcome) or the dashboard, then rerun", file=sys.stderr)
        return 1
    return 0
