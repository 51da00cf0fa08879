"""``vitac bench NAME [--json]``: run one benchmark (or ``all``) and print its figures.

Each bench is a module with ``run(options: BenchOptions) -> BenchReport`` (see
:mod:`vitac.runtime.bench`). With ``--json`` exactly one JSON document goes to stdout
(for ``all``: ``{"bench": "all", "reports": [...]}``, each report with its ``wall_s``, or
``{"bench", "error"}`` for a bench that could not run: the others still run and the exit
status is 1); progress and logs go to stderr. ``all`` runs each bench at the sizes in
:data:`ALL_OPTIONS` unless the command line sets ``--quick``, ``--repeats`` or ``--config``.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import sys
import time

from vitac.runtime.bench import BenchOptions, BenchReport

BENCHES: dict[str, str] = {
    "contact": "vitac.runtime.benches.contact",
    "ik": "vitac.runtime.benches.ik",
    "sim": "vitac.runtime.benches.sim",
    "train": "vitac.train.bench",
    "inference": "vitac.export.bench",
    "control": "vitac.runtime.benches.control",
    "stop": "vitac.runtime.benches.stop",
    "episode_list": "vitac.runtime.benches.episode_list",
    "teleop": "vitac.bench_teleop",
    "api": "vitac.server.bench",
    "remote": "vitac.bench_remote",
    "viewer": "vitac.runtime.viewer.bench",
    "tactile_optics": "vitac.runtime.benches.tactile_optics",
}


#: Options each bench gets under ``vitac bench all`` when the command line sets none
#: (no --quick, --repeats, --config): sizes chosen so the whole report finishes in about
#: 15 minutes on a 2-core CPU (docs/benchmarks.md). The issues' baselines for inference and
#: the control loop are paper-size; the paper-size training step (0.37 samples/s for
#: LeRobot) alone would take that long, so ``all`` trains at 96 px: ``vitac bench train
#: --config paper`` measures it.
ALL_OPTIONS: dict[str, dict[str, object]] = {
    "contact": {},
    "ik": {},
    "sim": {},
    "train": {"config": "small"},
    "inference": {"config": "paper"},
    "control": {"config": "paper", "repeats": 20},
    "stop": {"quick": True},
    "episode_list": {},
    "teleop": {"quick": True},
    "api": {},
    "remote": {"quick": True},
    "viewer": {"quick": True},
    "tactile_optics": {"quick": True},
}


def options_for_all(name: str, options: BenchOptions) -> BenchOptions:
    """The options bench ``name`` runs with under ``all``: the command line's, else :data:`ALL_OPTIONS`."""
    if options.quick or options.repeats is not None or options.config is not None:
        return options
    return dataclasses.replace(options, **ALL_OPTIONS.get(name, {}))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=[*BENCHES, "all"], help="which benchmark")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    parser.add_argument("--config", choices=["paper", "small"], default=None,
                        help="model size for train/inference/control benches (default: bench's own)")
    parser.add_argument("--quick", action="store_true", help="fewer repeats (smoke run)")
    parser.add_argument("--repeats", type=int, default=None, help="override the number of timed repeats")
    parser.add_argument("--model", default=None, help="ONNX model for benches that run one")


#: Runtime benches that time a model: without ``--model`` they get a random-weight one from
#: :func:`vitac.bench_models.cached_random_model` (runtime/ cannot build it: no torch there).
RANDOM_MODEL_BENCHES: frozenset[str] = frozenset({"control"})


def run_one(name: str, options: BenchOptions) -> BenchReport:
    if name in RANDOM_MODEL_BENCHES and not options.model:
        from vitac.bench_models import cached_random_model

        model = cached_random_model(options.config or "paper")
        options = dataclasses.replace(options, model=str(model), random_model=True)
    module = importlib.import_module(BENCHES[name])
    return module.run(options)


def run(args: argparse.Namespace) -> int:
    options = BenchOptions(config=args.config, quick=args.quick, repeats=args.repeats, model=args.model)
    if args.name != "all":
        report = run_one(args.name, options)
        print(json.dumps(report.to_dict(), indent=None) if args.json else report.to_table())
        return 0
    # all: every bench in turn; one that cannot run is reported and the others still run
    reports: list[dict] = []
    failed = []
    for name in BENCHES:
        opts = options_for_all(name, options)
        print(f"[bench] {name} ({', '.join(f'{k}={v}' for k, v in dataclasses.asdict(opts).items() if v)}) ...",
              file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            report = run_one(name, opts)
        except Exception as exc:  # noqa: BLE001 - a missing extra or a broken bench must not lose the rest
            failed.append(name)
            print(f"[bench] {name} failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            reports.append({"bench": name, "error": f"{type(exc).__name__}: {exc}"})
            continue
        doc = report.to_dict()
        doc["wall_s"] = round(time.perf_counter() - t0, 1)
        reports.append(doc)
        print(f"[bench] {name}: {doc['wall_s']} s", file=sys.stderr, flush=True)
        if not args.json:
            print(report.to_table())
    if args.json:
        print(json.dumps({"bench": "all", "reports": reports}, indent=None))
    if failed:
        print(f"[bench] failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0
