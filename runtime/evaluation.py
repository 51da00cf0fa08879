"""Closed-loop evaluation on the simulator: seeded trials through the tracing controller.

One *trial* is one tracing run of the :class:`~vitac.runtime.control.tracing_controller.TracingController`
on the embedded simulator in simulated-clock (lockstep) mode, for one object preset and one
seed, classified from the simulator's ground truth into the paper's outcome classes
(section IV-D, :mod:`vitac.runtime.outcome`). An *evaluation* runs ``trials`` trials per
object, optionally in parallel processes, and tabulates them per object and overall (the
paper's Tables I-III): success rate with its Wilson 95 % interval, the counts of every
failure class, success time (mean ± sd) and completion ratio ``||p_T - p_0|| / L``.

Seeds. Trial ``i`` of object ``o`` under base seed ``s`` runs scene seed
:func:`trial_seed` ``= SeedSequence([s, object_id(o), i, EVAL_SEED_SALT])``, ``object_id``
the object's position in ``SEEN_OBJECTS + UNSEEN_OBJECTS`` (CRC32 of the name for other
presets). The seed does not depend on which other objects or how many trials are run, so
``--seed 0 --trials 20`` contains the first 10 trials of ``--seed 0 --trials 10``. The salt
word keeps evaluation layouts apart from the training collection, whose episodes use
``SeedSequence([s, object_id, i])`` (:func:`vitac.runtime.sim.collect.episode_seed`):
``--seed 0`` here is never a layout the policy was trained on (the 32-bit seeds of the two
schemes come from different entropy pools; :func:`trial_seeds` checks a plan against the
collection seeds of the same base seed and index range).

Determinism. In simulated time a trial's result depends only on the seed, the policy and
the modelled inference latency: for an ONNX policy the controller models a *fixed* latency
(:attr:`EvalConfig.inference_latency_s`, default 30 ms) instead of the measured wall time,
so serial and parallel runs, fast and slow machines give the same table. (onnxruntime with a
different number of intra-op threads may differ in the last float bits; keep ``threads``
fixed when comparing runs bit for bit.)
"""
from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import os
import sys
import tempfile
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import ControllerError, InputError, ModelError
from vitac.runtime.outcome import OUTCOMES, Outcome, TrialResult, outcome_table, wilson_interval

__all__ = [
    "EVAL_SEED_SALT",
    "EvalConfig",
    "EvalResult",
    "BundledModelMissing",
    "default_model_path",
    "resolve_model",
    "trial_seed",
    "trial_seeds",
    "run_trial",
    "run_evaluation",
    "evaluation_table",
    "evaluation_document",
]

log = logging.getLogger(__name__)

#: Extra entropy word of the evaluation seeds ("EVAL" in hex-speak); see the module docstring.
EVAL_SEED_SALT = 0xE7A1


class BundledModelMissing(ModelError):
    """``--model`` was not given and the bundled policy is not installed.

    Attributes:
        path: where the bundled model was looked for.
    """

    def __init__(self, path: Path):
        self.path = path
        super().__init__(f"no --model given and the bundled policy {str(path)!r} does not exist; "
                         f"pass --model MODEL.onnx, evaluate the scripted expert with --policy expert, "
                         f"or build the bundled sim policy with `make sim-model`")


def default_model_path() -> Path:
    """The bundled simulator policy: ``vitac.runtime.assets.ASSETS_DIR / "sim_policy.onnx"``."""
    from vitac.runtime import assets

    base = getattr(assets, "ASSETS_DIR", None)
    return (Path(base) if base is not None else Path(assets.__file__).parent) / "sim_policy.onnx"


def resolve_model(model: str | Path | None, policy: str = "onnx") -> Path | None:
    """The model file an evaluation runs: ``model``, else the bundled one; None for the expert.

    Raises:
        BundledModelMissing: no ``model`` and no bundled policy.
        ModelError: ``model`` names a file that does not exist.
    """
    if policy == "expert":
        return None
    if model is None:
        path = default_model_path()
        if not path.is_file():
            raise BundledModelMissing(path)
        return path
    path = Path(model)
    if not path.is_file():
        raise ModelError(f"model file {str(path)!r} does not exist (expected an exported .onnx from `vitac export`)")
    return path


def _object_id(name: str) -> int:
    from vitac.runtime.sim.objects import SEEN_OBJECTS, UNSEEN_OBJECTS

    order = tuple(SEEN_OBJECTS) + tuple(UNSEEN_OBJECTS)
    return order.index(name) if name in order else 1000 + zlib.crc32(name.encode())


def trial_seed(seed: int, object_name: str, index: int) -> int:
    """Scene seed of trial ``index`` of ``object_name`` under base ``seed`` (module docstring).

    Raises:
        InputError: a negative seed or index.
    """
    if int(seed) < 0 or int(index) < 0:
        raise InputError("seed/index", "non-negative integers", f"seed={seed}, index={index}")
    words = [int(seed), _object_id(object_name), int(index), EVAL_SEED_SALT]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def trial_seeds(seed: int, objects: Sequence[str], trials: int) -> list[tuple[str, int, int]]:
    """The plan ``[(object, index, scene seed), ...]`` in (object, index) order.

    Raises:
        InputError: ``trials < 1``, no objects, or (never expected) a seed that coincides with
            a training-collection seed of the same base seed and index range.
    """
    from vitac.runtime.sim.collect import episode_seed
    from vitac.runtime.sim.objects import get_preset

    if int(trials) < 1:
        raise InputError("trials", ">= 1", repr(trials))
    if not objects:
        raise InputError("objects", "at least one object preset", repr(list(objects)))
    plan = []
    for name in objects:
        get_preset(name)  # SimError naming the known presets
        collection = {episode_seed(seed, name, i) for i in range(trials)}
        for i in range(trials):
            s = trial_seed(seed, name, i)
            if s in collection:
                raise InputError("seed", "an evaluation seed disjoint from the collection seeds",
                                 f"trial {i} of {name!r} (scene seed {s}) equals a `vitac sim collect` seed")
            plan.append((name, i, s))
    return plan


class EvalConfig(ConfigModel):
    """What an evaluation runs.

    Attributes:
        objects: simulator object presets (paper: the seen ``shoelace, cable, towel, cloth``).
        trials: trials per object (paper: 10; ``make ablation``: >= 25 per object).
        seed: base seed; scene seeds derive from it (:func:`trial_seed`).
        policy: ``onnx`` (an exported model) or ``expert`` (the scripted tactile-servo expert).
        model: the ``.onnx`` file (``policy="onnx"``); None = the bundled sim policy.
        image_size: side of both rendered camera images [px]; None = the model's input size
            when its preprocessing has no crop, else the simulator's default (480).
        workers: parallel processes (1 = in this process).
        threads: onnxruntime intra-op threads per process (0 = all cores when ``workers == 1``,
            one per process otherwise).
        inference_latency_s: modelled inference latency of an ONNX policy in simulated time
            [s] (fixed, for reproducibility); None = the measured wall time of each call.
        max_duration_s: longest trial before a controlled stop, in simulated time [s]
            (None = the controller's default, 60 s).
        trial_timeout_s: wall-clock limit of one trial [s]; past it the evaluation fails.
        episodes_dir: record every trial as an episode file there (None = no files).
        controller: further :class:`~vitac.runtime.control.config.ControllerConfig` overrides.
    """

    objects: tuple[str, ...] = ("shoelace", "cable", "towel", "cloth")
    trials: int = Field(20, ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    policy: Literal["onnx", "expert"] = "onnx"
    model: Path | None = None
    image_size: int | None = Field(None, ge=16, le=4096)
    workers: int = Field(1, ge=1, le=256)
    threads: int = Field(0, ge=0, le=256)
    inference_latency_s: float | None = Field(0.03, ge=0.0, le=10.0)
    max_duration_s: float | None = Field(None, gt=0.0, le=3600.0)
    trial_timeout_s: float = Field(900.0, gt=0.0)
    episodes_dir: Path | None = None
    controller: dict[str, Any] = Field(default_factory=dict)

    @field_validator("objects", mode="before")
    @classmethod
    def _split(cls, v: Any) -> Any:
        if isinstance(v, str):
            v = [s.strip() for s in v.split(",") if s.strip()]
        return v

    @field_validator("objects")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        from vitac.runtime.sim.objects import PRESETS

        if not v:
            raise ValueError("at least one object preset is needed")
        unknown = [o for o in v if o not in PRESETS]
        if unknown:
            raise ValueError(f"unknown object preset(s) {unknown}; known: {sorted(PRESETS)}")
        if len(set(v)) != len(v):
            raise ValueError(f"objects repeated: {list(v)}")
        return v


# ---------------------------------------------------------------------- one trial
_POLICIES: dict[tuple[str, int], Any] = {}


def _onnx_policy(model: Path, threads: int):
    """One loaded OnnxPolicy per (file, threads) and process (loading costs a session build)."""
    key = (str(Path(model).resolve()), int(threads))
    if key not in _POLICIES:
        from vitac.runtime.control.factory import load_policy

        _POLICIES[key] = load_policy(model, {"providers": ["cpu"], "intra_op_threads": int(threads)}
                                     if threads else {"providers": ["cpu"]})
    return _POLICIES[key]


def _image_size_for(policy: Any, requested: int | None) -> int | None:
    """Render size: the request, else the model's square input size when it needs no crop."""
    if requested is not None:
        return requested
    pre = getattr(policy, "preprocessing", None) or {}
    sizes = {tuple(p.size) for p in pre.values() if getattr(p, "crop", None) is None}
    if len(pre) == 2 and len(sizes) == 1:
        w, h = next(iter(sizes))
        if w == h:
            return int(w)
    return None


def run_trial(object_name: str, seed: int, config: EvalConfig, index: int = 0) -> dict[str, Any]:
    """Run one closed-loop trial in simulated time and classify it.

    Args:
        object_name: simulator object preset.
        seed: the scene seed (:func:`trial_seed`).
        config: the evaluation settings (policy, model, image size, latency...).
        index: the trial's index within its object (recorded only).

    Returns:
        ``TrialResult.to_dict()`` plus ``index``, ``steps``, ``stop_reason``, ``state``,
        ``sim_event`` (the simulator's last event: a collision, a drop...) and ``episode``
        (the file, when recording).

    Raises:
        ModelError: the model cannot be loaded. ControllerError: the controller refused to
            start, produced no outcome, or the trial overran ``trial_timeout_s``.
    """
    from vitac.runtime.control import TraceParams, build_sim_controller
    from vitac.runtime.control.states import StartRefused

    overrides = dict(config.controller)
    overrides.setdefault("record", config.episodes_dir is not None)
    if config.policy == "onnx":
        model_path = resolve_model(config.model, "onnx")
        policy = _onnx_policy(model_path, config.threads)
        if config.inference_latency_s is not None:
            overrides.setdefault("sim_inference_latency_s", config.inference_latency_s)
        image_size = _image_size_for(policy, config.image_size)
    else:
        policy, image_size = None, config.image_size
    # the controller names files by wall-clock time: record into a per-process directory and
    # move each file to a name fixed by the trial, so parallel workers never collide
    scratch = None if config.episodes_dir is not None else tempfile.TemporaryDirectory(prefix="vitac-eval-")
    episodes_dir = Path(scratch.name) if scratch is not None else _scratch_dir(config.episodes_dir)
    controller = build_sim_controller(object_name, model=policy, episodes_dir=episodes_dir, seed=seed,
                                      realtime=False, config=overrides, policy=config.policy,
                                      image_size=image_size)
    try:
        params = TraceParams(max_duration_s=config.max_duration_s)
        try:
            summary = controller.run_episode(params, timeout=config.trial_timeout_s)
        except StartRefused as exc:
            raise ControllerError(f"trial {index} of {object_name!r} (seed {seed}): start refused: {exc}") from None
        except ControllerError as exc:
            raise ControllerError(f"trial {index} of {object_name!r} (seed {seed}): {exc}") from None
    finally:
        controller.close()
        if scratch is not None:
            scratch.cleanup()
    out = summary.outcome or {}
    if out.get("outcome") is None:
        raise ControllerError(f"trial {index} of {object_name!r} (seed {seed}): the run produced no outcome "
                              f"(stop reason {summary.stop_reason!r})")
    episode = None
    if summary.path is not None and config.episodes_dir is not None:
        episode = Path(config.episodes_dir) / f"{object_name}_{index:03d}_s{seed}.hdf5"
        os.replace(summary.path, episode)
    reason = summary.stop_reason
    if summary.fault is not None:
        reason = f"{reason}: {summary.fault.message}"
    sim_event = str(out.get("sim_event") or "")
    if sim_event:
        reason = f"{reason} (sim: {sim_event})"
    trial = TrialResult(object=object_name, seed=int(seed), outcome=Outcome(out["outcome"]),
                        completion_ratio=float(out["completion_ratio"]), success_time_s=out.get("success_time_s"),
                        duration_s=float(out.get("duration_s", summary.duration_s)), reason=reason)
    return {**trial.to_dict(), "index": int(index), "steps": int(summary.steps), "stop_reason": summary.stop_reason,
            "state": summary.state.value, "sim_event": sim_event,
            "episode": str(episode) if episode is not None else None}


def _scratch_dir(episodes_dir: Path) -> Path:
    """A per-process hidden directory under ``episodes_dir`` where the controller writes its files."""
    path = Path(episodes_dir) / f".vitac-eval-{os.getpid()}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _trial_job(job: tuple[str, int, int, dict]) -> dict[str, Any]:
    name, index, seed, cfg = job
    return run_trial(name, seed, EvalConfig.model_validate(cfg), index)


# ---------------------------------------------------------------------- many trials
class EvalResult:
    """The trials of an evaluation and their table.

    Attributes:
        config: the :class:`EvalConfig` that ran.
        trials: per-trial dictionaries (:func:`run_trial`), in (object, index) order.
        model: the model file (None for the expert).
    """

    def __init__(self, config: EvalConfig, trials: list[dict[str, Any]], model: Path | None):
        self.config, self.trials, self.model = config, trials, model

    @property
    def results(self) -> list[TrialResult]:
        """The trials as :class:`TrialResult` objects."""
        return [TrialResult.from_dict(t) for t in self.trials]

    def table(self) -> dict[str, Any]:
        """:func:`evaluation_table` of the trials."""
        return evaluation_table(self.trials)

    def to_dict(self) -> dict[str, Any]:
        """The ``vitac eval --json`` document (:func:`evaluation_document`)."""
        return evaluation_document(self.trials, self.config, self.model)


def run_evaluation(config: EvalConfig, progress: bool = True,
                   on_trial: Callable[[dict[str, Any]], None] | None = None) -> EvalResult:
    """Run ``config.trials`` trials per object, in ``config.workers`` processes.

    Args:
        config: what to run.
        progress: show a tqdm progress bar on stderr.
        on_trial: called with each finished trial's dictionary (in completion order).

    Returns:
        The :class:`EvalResult`, trials in (object, index) order whatever the worker count.

    Raises:
        BundledModelMissing / ModelError: no usable model. ConfigError: a bad controller
            override. ControllerError: a trial failed.
    """
    from tqdm import tqdm

    from vitac.runtime.config import build_config
    from vitac.runtime.control.config import ControllerConfig

    build_config(ControllerConfig, dict(config.controller))  # a bad override fails here, not in a worker
    model = resolve_model(config.model, config.policy)
    cfg = config.model_copy(update={"model": model})
    plan = trial_seeds(cfg.seed, cfg.objects, cfg.trials)
    workers = min(cfg.workers, len(plan))
    if cfg.policy == "onnx" and cfg.threads == 0 and workers > 1:
        cfg = cfg.model_copy(update={"threads": 1})
    if cfg.episodes_dir is not None:
        Path(cfg.episodes_dir).mkdir(parents=True, exist_ok=True)
    doc = cfg.model_dump(mode="json")
    jobs = [(name, i, s, doc) for name, i, s in plan]
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), desc=f"eval {cfg.policy}", unit="trial", disable=not progress,
               dynamic_ncols=True, file=sys.stderr)

    def done(i: int, trial: dict[str, Any]) -> None:
        results[i] = trial
        bar.set_postfix_str(_running_rate(results), refresh=False)
        bar.update(1)
        if on_trial is not None:
            on_trial(trial)

    try:
        if workers <= 1:
            for i, job in enumerate(jobs):
                done(i, _trial_job(job))
        else:
            ctx = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = {pool.submit(_trial_job, job): i for i, job in enumerate(jobs)}
                try:
                    for fut in concurrent.futures.as_completed(futures):
                        done(futures[fut], fut.result())
                except BaseException:
                    for fut in futures:
                        fut.cancel()
                    raise
    finally:
        bar.close()
        if cfg.episodes_dir is not None:
            for scratch in Path(cfg.episodes_dir).glob(".vitac-eval-*"):
                try:
                    scratch.rmdir()  # only when empty: a failed trial's leftovers stay for inspection
                except OSError:
                    pass
    return EvalResult(cfg, [r for r in results if r is not None], model)


def _running_rate(results: Sequence[dict[str, Any] | None]) -> str:
    done = [r for r in results if r is not None]
    k = sum(r["outcome"] == Outcome.SUCCESS.value for r in done)
    return f"success {k}/{len(done)}"


# ---------------------------------------------------------------------- the table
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
    """:func:`~vitac.runtime.outcome.outcome_table` with every class's rate and Wilson interval.

    Returns:
        ``{"objects": {name: entry}, "overall": entry}``; an entry is the outcome-table summary
        (``n``, ``counts``, ``success_rate``, ``success_interval``, success time and completion
        ratio mean/sd) plus ``<class>_rate`` (a fraction) and ``<class>_interval`` ``[lo, hi]``
        for ``success``, ``robot_collision``, ``early_stopping``, ``over_tracing`` and
        ``object_dropping``.
    """
    table = outcome_table(trials)
    return {"objects": {k: _rates(v) for k, v in table["objects"].items()}, "overall": _rates(table["overall"])}


def evaluation_document(trials: Sequence[Mapping[str, Any]], config: EvalConfig | None = None,
                        model: Path | None = None) -> dict[str, Any]:
    """The ``--json`` document: ``{"objects", "overall", "trials", "config", "model"}``.

    ``objects`` / ``overall``: :func:`evaluation_table`; ``trials``: one dictionary per trial;
    ``config``: the evaluation settings; ``model``: the model file and its fingerprint (None for
    the expert).
    """
    table = evaluation_table(trials)
    model_doc = None
    if model is not None:
        model_doc = {"path": str(model)}
        try:
            from vitac.runtime.policy import load_model_metadata

            meta, _ = load_model_metadata(model)
            for key in ("dataset_fingerprint", "state_space", "chunk_size", "fps"):
                if hasattr(meta, key):
                    model_doc[key] = getattr(meta, key)
        except Exception as exc:  # the table is still valid without the model's description
            log.debug("model metadata not read: %s", exc)
    return {"objects": table["objects"], "overall": table["overall"], "trials": [dict(t) for t in trials],
            "config": config.model_dump(mode="json") if config is not None else None, "model": model_doc}
