"""``vitac sim``: simulator tools — collect expert demonstrations, tabulate the expert's outcomes.

``vitac sim collect --out DIR --objects shoelace,cable,towel,cloth --episodes 25 --seed 0
[--image-size 480] [--tactile-size N] [--workers N] [--engine geometric|mujoco]`` writes one labelled episode file per
demonstration (30 Hz, both state spaces, actions, labels and simulator ground truth), with a
progress bar; deterministic for a seed.

``vitac sim expert-eval --objects ... --episodes 100 --seed 0 [--image-size 128] [--json]`` runs the scripted
expert closed-loop (no files written), classifies each trial with
:mod:`vitac.runtime.evaluation.outcome` and prints the paper's outcome table with Wilson 95 % intervals
(``--json``: one JSON document on stdout, ``{"table": ..., "trials": [...], "config": ...}``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vitac.runtime.errors import InputError

__all__ = ["add_arguments", "run", "parse_objects"]


def parse_objects(text: str) -> list[str]:
    """Comma-separated object names (``seen``/``unseen``/``all`` expand to the preset groups).

    Raises:
        SimError: an unknown object name.
    """
    from vitac.runtime.sim.objects import SEEN_OBJECTS, UNSEEN_OBJECTS, get_preset

    groups = {"seen": SEEN_OBJECTS, "unseen": UNSEEN_OBJECTS, "all": SEEN_OBJECTS + UNSEEN_OBJECTS}
    names: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        for name in groups.get(part, (part,)):
            get_preset(name)
            if name not in names:
                names.append(name)
    if not names:
        raise InputError("--objects", "at least one object name", repr(text))
    return names


def _common(p: argparse.ArgumentParser, episodes: int, image_size: int) -> None:
    p.add_argument("--objects", default="shoelace,cable,towel,cloth",
                   help="comma-separated presets, or seen / unseen / all (default: the four seen objects)")
    p.add_argument("--episodes", type=int, default=episodes, help=f"episodes per object (default {episodes})")
    p.add_argument("--seed", type=int, default=0, help="base seed; per-episode seeds derive from it (default 0)")
    p.add_argument("--image-size", type=int, default=image_size,
                   help=f"top and tactile image side [px] (default {image_size})")
    p.add_argument("--tactile-size", type=int, default=None,
                   help="tactile image side [px] if different from --image-size (>= 96 for contact extraction)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--engine", choices=["geometric", "mujoco"], default="geometric",
                   help="simulator engine: geometric (fast double, default) or mujoco (physics, the 'sim' extra; "
                        "docs/simulator-mujoco.md)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``collect`` and ``expert-eval`` sub-commands."""
    sub = parser.add_subparsers(dest="sim_command", required=True, metavar="{collect,expert-eval}")
    c = sub.add_parser("collect", help="write labelled expert demonstrations as episode files")
    c.add_argument("--out", required=True, help="output directory (created)")
    _common(c, 25, 480)
    c.add_argument("--overwrite", action="store_true", help="replace existing episode files")
    c.add_argument("--no-labels", action="store_true", help="do not label the episodes after writing")
    c.add_argument("--tactile-codec", choices=["png", "jpeg"], default="png",
                   help="tactile image codec: png (lossless, default) or jpeg (~10x smaller frames at 480 px)")
    c.add_argument("--length-jitter", type=float, default=0.0,
                   help="shorten each demonstration's traced length by up to this fraction, seeded (default 0: "
                        "the preset lengths; docs/evaluation.md has what 0.15 did to the small policy)")
    c.add_argument("--set-aside-failures", action="store_true",
                   help="move the demonstrations the expert failed into OUT/failed/ (kept, not trained on: "
                        "training reads OUT's own files only); the MuJoCo expert drops some")
    e = sub.add_parser("expert-eval", help="closed-loop outcome table of the scripted expert (no files)")
    _common(e, 100, 128)
    e.add_argument("--json", action="store_true", help="print one JSON document on stdout")


def set_aside_failures(paths: list[Path], trials: list, overwrite: bool = False) -> list[Path]:
    """Move the episode files whose trial did not succeed into ``failed/`` beside them; returns the new paths.

    Each move is a rename within one file system (atomic); an existing file of the same name
    there is an :class:`~vitac.runtime.errors.InputError` unless ``overwrite`` (the collection's
    ``--overwrite``) replaces it.
    """
    moved = []
    for path, trial in zip(paths, trials):
        if trial.outcome.value == "success":
            continue
        target = path.parent / "failed" / path.name
        if target.exists() and not overwrite:
            raise InputError("--set-aside-failures", f"no file {target} yet", "it exists (remove it or use --out elsewhere)")
        target.parent.mkdir(exist_ok=True)
        path.rename(target)
        moved.append(target)
    return moved


def _sizes(args: argparse.Namespace) -> tuple[int, int]:
    size = int(args.image_size)
    tactile = int(args.tactile_size) if args.tactile_size is not None else size
    if size < 16:
        raise InputError("--image-size", ">= 16 px", str(size))
    if tactile < 16:
        raise InputError("--tactile-size", ">= 16 px", str(tactile))
    if args.episodes < 1:
        raise InputError("--episodes", ">= 1", str(args.episodes))
    if args.workers < 1:
        raise InputError("--workers", ">= 1", str(args.workers))
    return size, tactile


def run(args: argparse.Namespace) -> int:
    """Run ``vitac sim collect`` or ``vitac sim expert-eval``; returns the exit status."""
    from vitac.runtime.evaluation.outcome import format_outcome_table, outcome_table
    from vitac.runtime.sim.collect import collect, evaluate_expert

    objects = parse_objects(args.objects)
    size, tactile = _sizes(args)
    progress = not args.no_progress
    if args.sim_command == "collect":
        paths, trials = collect(args.out, objects, args.episodes, args.seed, image_size=size,
                                tactile_size=tactile, workers=args.workers, overwrite=args.overwrite,
                                label=not args.no_labels, progress=progress, tactile_codec=args.tactile_codec,
                                length_jitter=args.length_jitter, engine=args.engine)
        table = outcome_table(trials)
        print(f"wrote {len(paths)} episode files to {args.out}", file=sys.stderr)
        if args.set_aside_failures:
            moved = set_aside_failures(paths, trials, overwrite=args.overwrite)
            if moved:
                print(f"set aside {len(moved)} failed demonstrations in {moved[0].parent}", file=sys.stderr)
        print(format_outcome_table(table))
        return 0
    trials = evaluate_expert(objects, args.episodes, args.seed, image_size=size, tactile_size=tactile,
                             workers=args.workers, progress=progress, engine=args.engine)
    table = outcome_table(trials)
    if args.json:
        doc = {"table": table, "trials": [t.to_dict() for t in trials],
               "config": {"objects": objects, "episodes": args.episodes, "seed": args.seed,
                          "image_size": size, "tactile_size": tactile, "engine": args.engine}}
        print(json.dumps(doc))
    else:
        print(format_outcome_table(table))
    return 0
