"""``vitac report EPISODE_DIR``: the paper's outcome table from recorded, labelled runs.

The tabulation (which verdict counts per file, what is left out and why, the ``--json``
document) is :mod:`vitac.runtime.evaluation.report`; this module parses the command line and
prints. Exit status 1 when no file is labelled.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", type=Path, help="directory of episode files (*.hdf5)")
    parser.add_argument("--labels-only", action="store_true",
                        help="count only a person's outcome labels, not outcomes the recorder measured (sim)")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    parser.add_argument("--plot", type=Path, default=None, help="write the figure (paper Fig. 6) to this file")


def run(args: argparse.Namespace) -> int:
    """Print the table of ``args.directory`` (or its JSON); 1 when nothing is labelled."""
    from vitac.runtime.evaluation.outcome import format_outcome_table
    from vitac.runtime.evaluation.report import report_document

    doc = report_document(args.directory, args.labels_only)
    n = doc["overall"]["n"]
    if args.plot is not None and n:
        from vitac.runtime.evaluation.plot import groups_from_table, plot_outcomes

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
