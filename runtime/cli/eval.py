"""``vitac eval``: closed-loop evaluation of a policy on the simulator (the paper's outcome table).

::

    vitac eval [--model model.onnx | --policy expert] --objects shoelace,cable,towel,cloth \\
               --trials 20 --seed 0 [--workers N] [--json] [--plot eval.png] [--out eval.json] \\
               [--set completion_threshold=0.97] [--episodes-dir DIR] [--resume | --overwrite]

Runs ``--trials`` seeded trials per object through the tracing controller in simulated time
(:mod:`vitac.runtime.evaluation.run`) and prints, per object and overall, the success rate with
its Wilson 95 % interval, the robot-collision, early-stopping, over-tracing and
object-dropping counts, the success time (mean ± sd) and the completion ratio (paper
section IV-D, Tables I-III). ``--model`` defaults to the bundled sim policy
(``vitac.runtime.assets/sim_policy.onnx``, built by ``make sim-model``).

``--json`` prints one JSON document on stdout (:func:`~vitac.runtime.evaluation.table.evaluation_document`):
``{"objects": {name: entry}, "groups": {"seen": entry, "unseen": entry}, "overall": entry, "trials": [...],
"config": {...}, "model": {...}}`` (``groups`` empty unless seen and unseen presets were both run),
an entry holding ``n``, ``counts``, ``<class>_rate`` fractions with ``<class>_interval``
Wilson 95 % intervals for every class, ``success_time_mean_s``/``_sd_s`` and
``completion_ratio_mean``/``_sd``. The progress bar and logs go to stderr.

With ``--out`` the document is rewritten (atomically) after every trial, ``"complete": false``
until the last one, so an interrupted run keeps what it measured. ``--resume`` takes the trials
of that file that this plan would rerun identically instead of running them
(:mod:`vitac.runtime.evaluation.resume`): an interrupted run resumes, and ``--trials 25`` extends
a ``--trials 10`` file by the 15 trials per object it lacks. An existing ``--out`` is refused
unless ``--resume`` or ``--overwrite`` says what to do with it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from vitac.runtime.errors import InputError

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, default=None,
                        help="exported .onnx policy (default: the bundled sim policy)")
    parser.add_argument("--policy", choices=["onnx", "expert"], default="onnx",
                        help="onnx = run --model; expert = the scripted tactile-servo expert (no model)")
    parser.add_argument("--objects", default="shoelace,cable,towel,cloth",
                        help="comma-separated presets; 'seen', 'unseen', 'all' expand (default: the seen four)")
    parser.add_argument("--trials", type=int, default=20, help="trials per object (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="base seed; trial seeds derive from it (default 0)")
    parser.add_argument("--workers", type=int, default=1,
                        help=f"parallel processes (default 1; this machine has {os.cpu_count()} cores)")
    parser.add_argument("--threads", type=int, default=0,
                        help="onnxruntime threads per process (0 = all cores for 1 worker, else 1)")
    parser.add_argument("--image-size", type=int, default=None,
                        help="rendered image side [px] (default: the model's input size, else 480)")
    parser.add_argument("--inference-latency-ms", type=float, default=30.0,
                        help="modelled inference latency of the ONNX policy in simulated time [ms]; "
                             "negative = measure each call (not reproducible) (default 30)")
    parser.add_argument("--max-duration", type=float, default=None,
                        help="longest trial in simulated time [s] (default: the controller's, 60)")
    parser.add_argument("--engine", choices=["geometric", "mujoco"], default="geometric",
                        help="simulator engine: geometric (fast double, default) or mujoco (physics, the 'sim' "
                             "extra; docs/simulator-mujoco.md)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="controller_set",
                        help="controller setting (ControllerConfig field, YAML value), e.g. completion_threshold=0.97")
    parser.add_argument("--episodes-dir", type=Path, default=None,
                        help="record every trial as an episode file in this directory")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON document to this file")
    parser.add_argument("--plot", type=Path, default=None, help="write the figure (paper Fig. 6) to this file")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the trials already in --out that this plan would rerun identically (same model, "
                             "seed and settings): resume an interrupted run or extend it to more --trials")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --out (without it or --resume, an existing file is refused)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the evaluation; print the table (or JSON); returns the exit status."""
    from vitac.runtime.config import build_config
    from vitac.runtime.evaluation.config import EvalConfig
    from vitac.runtime.evaluation.outcome import format_outcome_table
    from vitac.runtime.evaluation.run import run_evaluation
    from vitac.runtime.sim.cli import parse_objects

    if args.trials < 1:
        raise InputError("--trials", ">= 1", str(args.trials))
    if args.workers < 1:
        raise InputError("--workers", ">= 1", str(args.workers))
    if args.policy == "expert" and args.model is not None:
        raise InputError("--model", "no model with --policy expert (the scripted expert needs none)", str(args.model))
    if args.resume and args.overwrite:
        raise InputError("--resume/--overwrite", "one of them (extend the file, or replace it)", "both")
    if args.plot is not None and args.plot.suffix.lower() not in (".png", ".pdf", ".svg", ".jpg"):
        raise InputError("--plot", "a .png, .pdf, .svg or .jpg file", str(args.plot))
    controller: dict = {}
    for item in args.controller_set:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError("--set", "KEY=VALUE", repr(item))
        import yaml

        controller[key.strip()] = yaml.safe_load(value)
    latency = None if args.inference_latency_ms < 0 else args.inference_latency_ms / 1e3
    cfg = build_config(EvalConfig, {
        "objects": parse_objects(args.objects), "trials": args.trials, "seed": args.seed, "policy": args.policy,
        "model": args.model, "image_size": args.image_size, "workers": args.workers, "threads": args.threads,
        "inference_latency_s": latency, "max_duration_s": args.max_duration, "episodes_dir": args.episodes_dir,
        "controller": controller, "sim": {"engine": args.engine} if args.engine != "geometric" else {}})
    if args.plot is not None:  # fail before the long run, not after it
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            from vitac.runtime.evaluation.plot import PlotUnavailable

            raise PlotUnavailable("needed by --plot") from None
    result = run_evaluation(cfg, progress=not args.no_progress, out=args.out, resume=args.resume,
                            overwrite=args.overwrite)
    doc = {**result.to_dict(), "complete": True}
    if args.plot is not None:
        from vitac.runtime.evaluation.plot import groups_from_table, plot_outcomes

        who = result.model.name if result.model is not None else "scripted expert"
        plot_outcomes(groups_from_table(doc), args.plot,
                      title=f"{who}: {cfg.trials} trials per object, seed {cfg.seed}")
    if args.json:
        print(json.dumps(doc))
    else:
        who = str(result.model) if result.model is not None else "scripted expert"
        print(f"policy: {who}; {cfg.trials} trials per object, seed {cfg.seed}, simulated time")
        print(format_outcome_table(doc))
        for path in (args.out, args.plot):
            if path is not None:
                print(f"wrote {path}", file=sys.stderr)
    return 0
