"""The paper's ablation (Table I) in simulation: collect once, train six variants, export, evaluate, tabulate.

``make ablation`` (or ``python -m vitac.train.ablation --out ablation``) runs, as plain
``vitac`` sub-commands in child processes (so ``--dry-run`` prints exactly what runs):

1. ``vitac sim collect`` -- one set of expert demonstrations of the seen objects
   (``--episodes`` per object; the paper: 25 x 4 = 100 demonstrations, section V-A);
2. per variant, ``vitac train --config small|paper [--ablation NAME]`` on that same data;
3. ``vitac export`` of the best checkpoint (lowest validation loss);
4. ``vitac eval`` with ``--trials`` seeded trials per object (default 25 x 4 = 100 per
   variant; the paper ran 10 x 4) on evaluation seeds disjoint from the collection's;

then writes ``OUT/table.md`` (Table I layout plus success time and completion ratio, and each
variant paired with Ours on the same scenes: :mod:`vitac.runtime.evaluation.paired`),
``OUT/results.json`` (every variant's table, commands, settings) and ``OUT/ablation.png``
(paper Fig. 6: success with Wilson 95 % bars, completion ratio, success time per variant).

Variants (paper Table I, :data:`vitac.train.configuration.ABLATIONS`): ``ours``,
``joint_space`` (14 joints + 2 grippers as state/action), ``no_vision``, ``no_tactile``,
``no_centre_loss`` (plain L1 instead of the centre-weighted L1, eq. 5), ``no_task_loss``
(no completion head, eq. 9-10: the run stops at the maximum duration).

On the MuJoCo physics engine (issue 17, docs/simulator-mujoco.md): ``--engine mujoco``
collects and evaluates there, ``--set-aside-failures`` trains on the expert's successful
demonstrations only, and ``--eval-set min_tcp_height_m=0.021`` gives the evaluation the
controller's table floor, as ``make sim-model-mujoco`` does (``make ablation-mujoco``).

Cost: ``small`` trains 100 demonstrations in about half an hour on a 2-core CPU, so the full
CPU run takes hours. Reduced runs: ``--episodes``, ``--epochs``, ``--trials``, ``--image-size``,
``--max-duration``, ``--variants``. Steps whose output exists are skipped (``--force`` redoes
them): an interrupted run continues where it stopped, and a larger ``--trials`` extends each
evaluation by the trials it lacks (``vitac eval --resume``). On a GPU, ``--config paper --device
cuda`` trains the paper-size variants (480² images, chunk 60; 15,000 epochs unless ``--epochs``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from vitac.runtime.atomic_files import write_text_atomic
from vitac.runtime.errors import InputError, VitacError
from vitac.runtime.evaluation.paired import format_paired_table, paired_against
from vitac.train.ablation_plan import VARIANT_LABELS, VARIANTS, AblationPlan, Step, plan_ablation

__all__ = ["VARIANTS", "VARIANT_LABELS", "AblationPlan", "Step", "plan_ablation", "run_plan", "write_outputs",
           "format_ablation_table", "add_arguments", "run", "main"]


class AblationError(VitacError):
    """A step of the ablation failed (its command and exit status are in the message)."""


def run_plan(plan: AblationPlan, force: bool = False, log=print) -> dict[str, float]:
    """Run the plan's steps in order, skipping those whose output exists (unless ``force``).

    Returns:
        step name -> wall time [s] of the steps that ran.

    Raises:
        AblationError: a step exited non-zero (its command and status are named).
    """
    plan.out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    for i, step in enumerate(plan.steps, 1):
        if step.done() and not force:
            log(f"[ablation {i}/{len(plan.steps)}] {step.name}: done already ({step.output})")
            continue
        if force and step.resumes and step.output.exists():
            step.output.unlink()  # --force redoes an evaluation: --resume would keep its trials
        log(f"[ablation {i}/{len(plan.steps)}] {step.name}: {step.shell()}")
        t0 = time.perf_counter()
        proc = subprocess.run(step.command(), env=env)
        times[step.name] = time.perf_counter() - t0
        if proc.returncode != 0:
            raise AblationError(f"step {step.name} failed with exit status {proc.returncode}: {step.shell()}")
        if step.output.suffix == ".done":  # commands whose output is a directory: mark completion
            step.output.parent.mkdir(parents=True, exist_ok=True)
            step.output.write_text(json.dumps({"command": step.shell(), "wall_s": times[step.name]}))
        log(f"[ablation {i}/{len(plan.steps)}] {step.name}: {times[step.name]:.0f} s")
    return times


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def format_ablation_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown table in the layout of the paper's Table I, plus success time and completion ratio.

    Args:
        results: variant -> ``vitac eval`` document (``overall`` entry used).
    """
    head = ("| Methods | Success rate (Wilson 95% CI) | Robot collision | Early stopping | Over-tracing "
            "| Object dropping | Success time [s] | Completion ratio |")
    lines = [head, "|" + "---|" * 8]
    for v, doc in results.items():
        s = doc["overall"]
        n = s["n"]
        lo, hi = s["success_interval"]
        rate = f"{_pct(s['success_rate'])}% [{_pct(lo)}, {_pct(hi)}]"
        c = s["counts"]
        t = s.get("success_time_mean_s")
        t_s = "-" if t is None else f"{t:.1f} ± {s.get('success_time_sd_s') or 0.0:.1f}"
        cr = s.get("completion_ratio_mean")
        cr_s = "-" if cr is None else f"{cr:.3f} ± {s.get('completion_ratio_sd') or 0.0:.3f}"
        name = VARIANT_LABELS.get(v, v)
        if v == "ours":
            name = f"**{name}**"
        lines.append(f"| {name} | {rate} | {c['robot_collision']}/{n} | {c['early_stopping']}/{n} | "
                     f"{c['over_tracing']}/{n} | {c['object_dropping']}/{n} | {t_s} | {cr_s} |")
    return "\n".join(lines)


_ENGINE_NOTE = {
    "geometric": "Simulator ground truth (mechanism-level simulator, not a physics engine), not the real robot.",
    "mujoco": "Simulator ground truth from the MuJoCo physics engine (docs/simulator-mujoco.md), not the real robot.",
}


def _atomic_write(path: Path, text: str) -> None:
    write_text_atomic(path, text)


def write_outputs(out: str | Path, results: Mapping[str, Mapping[str, Any]], settings: Mapping[str, Any] | None = None,
                  commands: Mapping[str, Sequence[str]] | None = None, times: Mapping[str, float] | None = None,
                  plot: bool = True) -> dict[str, Path]:
    """Write ``table.md``, ``results.json`` and (if matplotlib is there) ``ablation.png`` into ``out``.

    Args:
        results: variant -> ``vitac eval`` document, in table order.
        settings: the plan's settings (recorded).
        commands: variant -> the shell lines that produced it.
        times: step -> wall time [s].
        plot: write the figure; a missing matplotlib is reported, not fatal.

    Returns:
        what was written: ``{"table": path, "results": path, "plot": path}`` (no ``plot`` when skipped).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not results:
        raise InputError("results", "at least one evaluated variant", "none")
    s = dict(settings or {})
    n = {v: doc["overall"]["n"] for v, doc in results.items()}
    md = ["# Ablation (paper Table I) in simulation", "",
          f"Evaluation: {', '.join(f'{VARIANT_LABELS.get(v, v)} n={k}' for v, k in n.items())} trials "
          f"(objects {s.get('objects', '?')}, seed {s.get('seed', '?')}); training: preset {s.get('config', '?')}, "
          f"{s.get('episodes', '?')} demonstrations per object, epochs {s.get('epochs') or 'preset'}, "
          f"image {s.get('image_size', '?')} px; {s.get('engine', 'geometric')} engine.", "",
          format_ablation_table(results), "",
          "Success rate with the Wilson 95 % interval; failure columns are counts over the trials; success time "
          "over successful trials (mean ± sd); completion ratio ||p_T - p_0|| / L over all trials (mean ± sd). "
          + _ENGINE_NOTE.get(s.get("engine", "geometric"), "Simulator ground truth, not the real robot."), ""]
    paired, unpaired = paired_against((results.get("ours") or {}).get("trials") or [],  # each variant vs Ours
                                      {v: d.get("trials") or [] for v, d in results.items() if v != "ours"})
    if paired:
        md += ["Paired with Ours (the same scenes; exact McNemar test, runtime/evaluation/paired.py):", "",
               format_paired_table({VARIANT_LABELS.get(v, v): c for v, c in paired.items()}, "Ours"), ""]
    md += [f"- not paired with Ours: {VARIANT_LABELS.get(v, v)}: {why}" for v, why in unpaired.items()]
    for v, doc in results.items():
        objs = doc.get("objects", {})
        if objs:
            md.append(f"- {VARIANT_LABELS.get(v, v)}: " + ", ".join(
                f"{o} {_pct(e['success_rate'])}% ({e['counts']['success']}/{e['n']})" for o, e in objs.items()))
    faults = [f"{VARIANT_LABELS.get(v, v)} {t['object']} #{t.get('index', '?')} ({t.get('reason', '')[:90]})"
              for v, d in results.items() for t in d.get("trials") or [] if t.get("state") == "fault"
              and str(t.get("stop_reason", "")).startswith("internal")]
    if faults:  # counted by where they stopped, but the simulator failed, not the policy
        md.append("- ended by an internal fault (counted by where the run stopped): " + "; ".join(faults))
    written = {"table": out / "table.md", "results": out / "results.json"}
    _atomic_write(written["table"], "\n".join(md) + "\n")
    doc = {"settings": s, "variants": {v: {"label": VARIANT_LABELS.get(v, v), "overall": d["overall"],
                                           "objects": d.get("objects", {}),
                                           "commands": list((commands or {}).get(v, [])),
                                           "model": d.get("model")} for v, d in results.items()},
           "paired_with_ours": paired, "times_s": dict(times or {})}
    _atomic_write(written["results"], json.dumps(doc, indent=1))
    if plot:
        from vitac.runtime.evaluation.plot import PlotUnavailable, plot_outcomes

        try:
            written["plot"] = plot_outcomes({VARIANT_LABELS.get(v, v): d["overall"] for v, d in results.items()},
                                            out / "ablation.png", title="Ablation (Table I) in simulation"
                                            + (" (MuJoCo)" if s.get("engine") == "mujoco" else ""))
        except PlotUnavailable as exc:
            print(f"ablation: no figure: {exc}", file=sys.stderr)
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("ablation"), help="output directory (default ablation/)")
    parser.add_argument("--variants", default="all", help=f"comma-separated among {', '.join(VARIANTS)} (default all)")
    parser.add_argument("--objects", default="seen", help="objects to collect and evaluate (default seen)")
    parser.add_argument("--episodes", type=int, default=25, help="demonstrations per object (default 25, the paper's)")
    parser.add_argument("--epochs", type=int, default=None, help="training epochs (default: the preset's)")
    parser.add_argument("--steps", type=int, default=None, dest="epochs_alias",
                        help="alias of --epochs (the trainer counts epochs)")
    parser.add_argument("--trials", type=int, default=25, help="evaluation trials per object (default 25: 100 per variant)")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("--config", choices=["small", "paper"], default="small", help="training preset (default small)")
    parser.add_argument("--image-size", type=int, default=None, help="network input side [px] (default: the preset's)")
    parser.add_argument("--collect-size", type=int, default=None, help="rendered side of the demonstrations [px]")
    parser.add_argument("--max-duration", type=float, default=None, help="longest evaluation trial, sim time [s]")
    parser.add_argument("--workers", type=int, default=1, help="processes for collection and evaluation")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="training device")
    parser.add_argument("--batch-size", type=int, default=None, help="training batch size")
    parser.add_argument("--exporter", choices=["dynamo", "torchscript"], default="dynamo",
                        help="vitac export --exporter (default dynamo: it keeps an ablated camera's input)")
    parser.add_argument("--train-arg", action="append", default=[], metavar="ARG",
                        help="extra `vitac train` argument (repeatable), e.g. --train-arg=--set=optim.lr=1e-4")
    parser.add_argument("--collect-seed", type=int, default=None,
                        help="base seed of the demonstrations (default: --seed; make sim-model uses 100)")
    parser.add_argument("--length-jitter", type=float, default=0.0,
                        help="vitac sim collect --length-jitter (default 0, as make sim-model)")
    parser.add_argument("--engine", choices=["geometric", "mujoco"], default="geometric",
                        help="simulator of the collection and the evaluation (default geometric)")
    parser.add_argument("--set-aside-failures", action="store_true",
                        help="train on the expert's successful demonstrations only (vitac sim collect flag)")
    parser.add_argument("--eval-set", action="append", default=[], metavar="KEY=VALUE",
                        help="controller setting of the evaluation (repeatable), e.g. min_tcp_height_m=0.021")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    parser.add_argument("--force", action="store_true", help="redo steps whose output exists")


def run(args: argparse.Namespace) -> int:
    """Plan, run (unless ``--dry-run``) and tabulate; returns the exit status."""
    epochs = args.epochs if args.epochs is not None else args.epochs_alias
    plan = plan_ablation(args.out, variants=args.variants, objects=args.objects, episodes=args.episodes,
                         epochs=epochs, trials=args.trials, seed=args.seed, config=args.config,
                         image_size=args.image_size, collect_size=args.collect_size, max_duration_s=args.max_duration,
                         workers=args.workers, device=args.device, batch_size=args.batch_size,
                         exporter=args.exporter, extra_train=args.train_arg, collect_seed=args.collect_seed,
                         length_jitter=args.length_jitter, engine=args.engine,
                         set_aside_failures=args.set_aside_failures, eval_set=args.eval_set)
    if args.dry_run:
        for step in plan.steps:
            print(step.shell())
        return 0
    previous = plan.out / "results.json"
    times: dict[str, float] = {}
    if previous.is_file() and not args.force:  # a resumed run keeps the wall times of the steps it skips
        try:
            times.update(json.loads(previous.read_text()).get("times_s", {}))
        except ValueError:
            pass
    times.update(run_plan(plan, force=args.force, log=lambda m: print(m, file=sys.stderr, flush=True)))
    results = {v: json.loads(plan.eval_json(v).read_text()) for v in plan.variants}
    commands = {v: [s.shell() for s in plan.steps if s.name in ("collect", f"train:{v}", f"export:{v}", f"eval:{v}")]
                for v in plan.variants}
    written = write_outputs(plan.out, results, plan.settings, commands, times)
    print(format_ablation_table(results))
    for path in written.values():
        print(f"wrote {path}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m vitac.train.ablation``."""
    parser = argparse.ArgumentParser(prog="python -m vitac.train.ablation", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except VitacError as exc:
        print(f"ablation: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
