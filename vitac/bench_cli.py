"""``vitac bench NAME [--json]``: run one benchmark (or ``all``) and print its figures.

Each bench is a module with ``run(options: BenchOptions) -> BenchReport`` (see
:mod:`vitac.runtime.bench`). With ``--json`` exactly one JSON document goes to stdout
(for ``all``: ``{"bench": "all", "reports": [...]}``); progress and logs go to stderr.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys

from vitac.runtime.bench import BenchOptions, BenchReport

BENCHES: dict[str, str] = {
    "contact": "vitac.runtime.benches.contact",
    "ik": "vitac.runtime.benches.ik",
    "sim": "vitac.runtime.benches.sim",
    "train": "vitac.train.bench",
    "inference": "vitac.export.bench",
    "control": "vitac.runtime.benches.control",
    "api": "vitac.server.bench",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=[*BENCHES, "all"], help="which benchmark")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    parser.add_argument("--config", choices=["paper", "small"], default=None,
                        help="model size for train/inference/control benches (default: bench's own)")
    parser.add_argument("--quick", action="store_true", help="fewer repeats (smoke run)")
    parser.add_argument("--repeats", type=int, default=None, help="override the number of timed repeats")
    parser.add_argument("--model", default=None, help="ONNX model for benches that run one")


def run_one(name: str, options: BenchOptions) -> BenchReport:
    module = importlib.import_module(BENCHES[name])
    return module.run(options)


def run(args: argparse.Namespace) -> int:
    options = BenchOptions(config=args.config, quick=args.quick, repeats=args.repeats, model=args.model)
    names = list(BENCHES) if args.name == "all" else [args.name]
    reports = []
    for name in names:
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        report = run_one(name, options)
        reports.append(report)
        if not args.json:
            print(report.to_table())
    if args.json:
        doc = reports[0].to_dict() if len(reports) == 1 else {"bench": "all", "reports": [r.to_dict() for r in reports]}
        print(json.dumps(doc, indent=None))
    return 0
