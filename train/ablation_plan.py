"""The ablation's plan: the variants of the paper's Table I and the ``vitac`` commands that run them.

:func:`plan_ablation` builds (does not run) the steps of :mod:`vitac.train.ablation`:
collect once, then per variant train, export and evaluate. Each :class:`Step` is a plain
``vitac`` command line (``--dry-run`` prints them) with the output whose presence means it is
done; an evaluation step always runs, with ``vitac eval --resume``: it runs only the trials its
document lacks, after checking the document was made by the same model and settings.
"""
from __future__ import annotations

import dataclasses
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vitac.runtime.errors import InputError

__all__ = ["VARIANTS", "VARIANT_LABELS", "Step", "AblationPlan", "plan_ablation"]


#: Variants in the row order of the paper's Table I; None = no override ("Ours").
VARIANTS: dict[str, str | None] = {
    "joint_space": "joint_space",
    "no_vision": "no_vision",
    "no_tactile": "no_tactile",
    "no_centre_loss": "no_centre_loss",
    "no_task_loss": "no_task_loss",
    "ours": None,
}

#: Row names as printed in the paper.
VARIANT_LABELS: dict[str, str] = {
    "joint_space": "Joint Space", "no_vision": "w/o Vision", "no_tactile": "w/o Tactile",
    "no_centre_loss": "w/o Center Loss", "no_task_loss": "w/o Task Loss", "ours": "Ours",
}


@dataclasses.dataclass(frozen=True)
class Step:
    """One command of the plan.

    Attributes:
        name: ``collect``, ``train:<variant>``, ``export:<variant>`` or ``eval:<variant>``.
        argv: the ``vitac`` arguments (run as ``python -m vitac ARGV``).
        output: the file whose existence means the step is done (the command's own output, or
            a ``.done`` mark the runner writes after a command whose output is a directory).
        resumes: the command resumes from its own output (an evaluation, ``vitac eval --resume``):
            it always runs, and runs only what the output lacks; it checks that the output was
            made by the same model and settings, which the output's presence alone cannot say.
    """

    name: str
    argv: tuple[str, ...]
    output: Path
    resumes: bool = False

    def done(self) -> bool:
        """Whether the step can be skipped: its output exists and it does not resume from it."""
        return self.output.exists() and not self.resumes

    def command(self) -> list[str]:
        """The full command line."""
        return [sys.executable, "-m", "vitac", *self.argv]

    def shell(self) -> str:
        """The command as one shell line (``vitac ...``)."""
        return "vitac " + " ".join(shlex.quote(a) for a in self.argv)


@dataclasses.dataclass(frozen=True)
class AblationPlan:
    """The steps of one ablation run and where its results go.

    Attributes:
        out: the output directory.
        variants: variant names in table order.
        steps: the commands, in run order.
        settings: the options that shaped the plan (recorded in results.json).
    """

    out: Path
    variants: tuple[str, ...]
    steps: tuple[Step, ...]
    settings: dict[str, Any]

    def eval_json(self, variant: str) -> Path:
        """The ``vitac eval --out`` document of ``variant``."""
        return self.out / "eval" / f"{variant}.json"


def _parse_variants(text: str | Sequence[str]) -> tuple[str, ...]:
    names = [s.strip() for s in text.split(",")] if isinstance(text, str) else list(text)
    names = [n for n in names if n]
    if names == ["all"] or not names:
        return tuple(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise InputError("--variants", f"names among {list(VARIANTS)} (or 'all')", repr(unknown))
    return tuple(v for v in VARIANTS if v in names)  # table order


def plan_ablation(out: str | Path, *, variants: str | Sequence[str] = "all", objects: str = "seen",
                  episodes: int = 25, epochs: int | None = None, trials: int = 25, seed: int = 0,
                  config: str = "small", image_size: int | None = None, collect_size: int | None = None,
                  max_duration_s: float | None = None, workers: int = 1, device: str | None = None,
                  batch_size: int | None = None, exporter: str = "dynamo",
                  extra_train: Sequence[str] = (), collect_seed: int | None = None,
                  length_jitter: float = 0.0, engine: str = "geometric", set_aside_failures: bool = False,
                  eval_set: Sequence[str] = ()) -> AblationPlan:
    """Build (not run) the ablation's commands.

    Args:
        out: output directory (``data/``, ``runs/<v>/``, ``models/<v>.onnx``, ``eval/<v>.json``).
        variants: comma-separated names or ``all`` (:data:`VARIANTS`).
        objects: objects to collect and evaluate (``seen`` = the paper's four).
        episodes: demonstrations per object (paper: 25).
        epochs: training epochs (None = the preset's: small 300, paper 15,000).
        trials: evaluation trials per object (>= 25 gives >= 100 per variant on 4 objects).
        seed: base seed of the collection, the training and the evaluation.
        config: ``small`` (CPU) or ``paper`` (480², chunk 60; a GPU).
        image_size: network input side [px] (None = the preset's: small 96, paper 480).
        collect_size: rendered image side of the demonstrations [px] (None = ``image_size``
            or the preset's).
        max_duration_s: longest evaluation trial in simulated time [s] (None = 60).
        workers: processes for collection and evaluation.
        device: training device (``cpu``, ``cuda``, ``auto``; None = the preset's ``auto``).
        batch_size: training batch size override.
        exporter: ``vitac export --exporter``; ``dynamo`` (the default) keeps the input of an
            ablated camera in the graph, the TorchScript exporter prunes it (``w/o Vision``
            then fails verification).
        extra_train: further ``vitac train`` arguments (``--set KEY=VALUE`` ...).
        collect_seed: base seed of the demonstrations (None = ``seed``; ``make sim-model``
            collects with 100, so ``--collect-seed 100`` trains on the bundled policy's data).
        length_jitter: ``vitac sim collect --length-jitter`` (0: the preset lengths, as
            ``make sim-model``).
        engine: the simulator of the collection and the evaluation, ``geometric`` or ``mujoco``.
        set_aside_failures: ``vitac sim collect --set-aside-failures`` (train on the expert's
            successes only).
        eval_set: controller settings of the evaluation (``KEY=VALUE``, ``vitac eval --set``).

    Raises:
        InputError: unknown variants, config or engine, non-positive counts, an ``eval_set``
            entry that is not ``KEY=VALUE``.
    """
    if config not in ("small", "paper"):
        raise InputError("--config", "'small' or 'paper'", repr(config))
    if engine not in ("geometric", "mujoco"):
        raise InputError("--engine", "'geometric' or 'mujoco'", repr(engine))
    bad_set = [kv for kv in eval_set if "=" not in kv or not kv.split("=", 1)[0]]
    if bad_set:
        raise InputError("--eval-set", "KEY=VALUE (a ControllerConfig field)", repr(bad_set))
    for name, value in (("--episodes", episodes), ("--trials", trials), ("--workers", workers)):
        if int(value) < 1:
            raise InputError(name, ">= 1", repr(value))
    if epochs is not None and int(epochs) < 1:
        raise InputError("--epochs", ">= 1", repr(epochs))
    if image_size is not None and int(image_size) < 16:
        raise InputError("--image-size", ">= 16 px", repr(image_size))
    names = _parse_variants(variants)
    out = Path(out)
    preset_size = 96 if config == "small" else 480
    net = int(image_size) if image_size is not None else preset_size
    render = int(collect_size) if collect_size is not None else net
    data = out / "data"
    steps = [Step("collect", ("sim", "collect", "--out", str(data), "--objects", objects, "--episodes",
                              str(episodes), "--seed", str(seed if collect_seed is None else collect_seed),
                              "--image-size", str(render), "--length-jitter", f"{length_jitter:g}", "--workers",
                              str(workers), "--engine", engine, "--no-progress")
                   + (("--set-aside-failures",) if set_aside_failures else ()), data / "collect.done")]
    for v in names:
        run_dir = out / "runs" / v
        train = ["train", "--data", str(data), "--out", str(run_dir), "--config", config, "--seed", str(seed),
                 "--no-progress"]
        if VARIANTS[v] is not None:
            train += ["--ablation", VARIANTS[v]]
        if epochs is not None:
            train += ["--epochs", str(epochs)]
        if batch_size is not None:
            train += ["--batch-size", str(batch_size)]
        if device is not None:
            train += ["--device", device]
        if net != preset_size:
            train += ["--set", f"policy.top_size=[{net}, {net}]", "--set", f"policy.tactile_size=[{net}, {net}]"]
        train += list(extra_train)
        steps.append(Step(f"train:{v}", tuple(train), run_dir / "train.done"))
        model = out / "models" / f"{v}.onnx"
        steps.append(Step(f"export:{v}", ("export", str(run_dir), "--out", str(model), "--data", str(data),
                                          "--exporter", exporter, "--quiet"), model))
        ev = ["eval", "--model", str(model), "--objects", objects, "--trials", str(trials), "--seed", str(seed),
              "--workers", str(workers), "--image-size", str(render), "--engine", engine,
              "--out", str(out / "eval" / f"{v}.json"), "--resume", "--no-progress"]
        for kv in eval_set:
            ev += ["--set", kv]
        if max_duration_s is not None:
            ev += ["--max-duration", str(max_duration_s)]
        steps.append(Step(f"eval:{v}", tuple(ev), out / "eval" / f"{v}.json", resumes=True))
    settings = {"variants": list(names), "objects": objects, "episodes": episodes, "epochs": epochs,
                "trials": trials, "seed": seed, "config": config, "image_size": net, "collect_size": render,
                "max_duration_s": max_duration_s, "workers": workers, "device": device, "batch_size": batch_size,
                "exporter": exporter, "extra_train": list(extra_train),
                "collect_seed": seed if collect_seed is None else collect_seed, "length_jitter": length_jitter,
                "engine": engine, "set_aside_failures": set_aside_failures, "eval_set": list(eval_set)}
    return AblationPlan(out, names, tuple(steps), settings)
