"""Running a closed-loop evaluation: seeded trials through the tracing controller on the simulator.

One *trial* is one tracing run of the
:class:`~vitac.runtime.control.tracing_controller.TracingController` on the embedded simulator
in simulated-clock (lockstep) mode, for one object preset and one seed, classified from the
simulator's ground truth into the paper's outcome classes (section IV-D,
:mod:`vitac.runtime.evaluation.outcome`). An *evaluation* runs ``trials`` trials per
object, optionally in parallel processes, and tabulates them per object and overall (the
paper's Tables I-III): success rate with its Wilson 95 % interval, the counts of every
failure class, success time (mean ± sd) and completion ratio ``||p_T - p_0|| / L``.

Determinism. In simulated time a trial's result depends only on the seed, the policy and
the modelled inference latency: for an ONNX policy the controller models a *fixed* latency
(:attr:`~vitac.runtime.evaluation.config.EvalConfig.inference_latency_s`, default 30 ms)
instead of the measured wall time, so serial and parallel runs, fast and slow machines give
the same table. (onnxruntime with a different number of intra-op threads may differ in the
last float bits; keep ``threads`` fixed when comparing runs bit for bit.)
"""
from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vitac.runtime.atomic_files import write_text_atomic
from vitac.runtime.errors import ControllerError, InputError
from vitac.runtime.evaluation.config import EvalConfig, resolve_model
from vitac.runtime.evaluation.outcome import Outcome, TrialResult
from vitac.runtime.evaluation.seeds import trial_seeds
from vitac.runtime.evaluation.table import evaluation_document, evaluation_table

__all__ = ["EvalResult", "run_trial", "run_evaluation"]


# ---------------------------------------------------------------------- one trial
_POLICIES: dict[tuple, Any] = {}


def _onnx_policy(model: Path, threads: int):
    """One loaded policy per (file, its version, threads) and process (loading costs a session
    build); a file rewritten since (``vitac model stop-rule``) is loaded again. A policy
    server's address (``ws://``) is keyed by the address."""
    from vitac.runtime.remote.address import is_remote_model

    if is_remote_model(model):
        key: tuple = (str(model), int(threads))
    else:
        resolved = Path(model).resolve()
        try:
            st = resolved.stat()
            key = (str(resolved), st.st_mtime_ns, st.st_size, st.st_ino, int(threads))
        except OSError:  # missing or unreadable: load_policy says so, naming the file
            key = (str(resolved), int(threads))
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
        seed: the scene seed (:func:`~vitac.runtime.evaluation.seeds.trial_seed`).
        config: the evaluation settings (policy, model, image size, latency...).
        index: the trial's index within its object (recorded only).

    Returns:
        ``TrialResult.to_dict()`` plus ``index``, ``steps``, ``stop_reason``, ``state``,
        ``sim_event`` (the simulator's last event: a collision, a drop...), ``end_error_m``
        (final contact arc length minus the object's length [m]: where the trace stopped
        relative to the end) and ``episode`` (the file, when recording).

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
                                      image_size=image_size, sim_overrides=config.sim or None)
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
            "end_error_m": None if out.get("end_error_m") is None else float(out["end_error_m"]),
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

    def __init__(self, config: EvalConfig, trials: list[dict[str, Any]], model: Path | None,
                 model_doc: dict[str, Any] | None = None, environment: dict[str, Any] | None = None):
        self.config, self.trials, self.model = config, trials, model
        self.model_doc, self.environment = model_doc, environment

    @property
    def results(self) -> list[TrialResult]:
        """The trials as :class:`TrialResult` objects."""
        return [TrialResult.from_dict(t) for t in self.trials]

    def table(self) -> dict[str, Any]:
        """:func:`evaluation_table` of the trials."""
        return evaluation_table(self.trials)

    def to_dict(self) -> dict[str, Any]:
        """The ``vitac eval --json`` document (:func:`evaluation_document`)."""
        return evaluation_document(self.trials, self.config, self.model, self.model_doc, self.environment)


def run_evaluation(config: EvalConfig, progress: bool = True,
                   on_trial: Callable[[dict[str, Any]], None] | None = None,
                   out: str | Path | None = None, resume: bool = False, overwrite: bool = False) -> EvalResult:
    """Run ``config.trials`` trials per object, in ``config.workers`` processes.

    Args:
        config: what to run.
        progress: show a tqdm progress bar on stderr.
        on_trial: called with each finished trial's dictionary (in completion order; not for
            reused trials).
        out: write the ``vitac eval --out`` document here, atomically after every trial
            (``"complete": false`` until the last), so an interrupted run keeps what it measured.
        resume: take the trials of ``out`` that this plan would rerun identically instead of
            running them (:func:`~vitac.runtime.evaluation.resume.reusable_trials`; a missing
            file = none): resume an interrupted run, or extend it to more trials.
        overwrite: replace an existing ``out`` (without it, or ``resume``, an existing file is
            refused: its trials are not silently replaced by the first checkpoint).

    Returns:
        The :class:`EvalResult`, trials in (object, index) order whatever the worker count.

    Raises:
        BundledModelMissing / ModelError: no usable model. ConfigError: a bad controller
            override. ControllerError: a trial failed (the trials that finished are in ``out``).
            InputError: ``resume`` without ``out``; ``out`` exists without ``resume`` or
            ``overwrite``; ``out`` does not match this evaluation.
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
    from vitac.runtime.evaluation.resume import reusable_trials, trial_environment
    from vitac.runtime.evaluation.table import model_document

    doc = cfg.model_dump(mode="json")
    if resume and out is None:
        raise InputError("--resume", "--out FILE (the document to resume and extend)", "no --out")
    if out is not None and Path(out).exists() and not (resume or overwrite):
        raise InputError(f"--out {out}", "a new file, or --resume to extend it, or --overwrite to replace it",
                         "the file exists")
    reused = {(t["object"], int(t["index"]), int(t["seed"])): t
              for t in (reusable_trials(out, doc, model, plan) if resume else ())}
    model_doc, environment = model_document(model), trial_environment(doc)  # once: the model file is hashed
    results: list[dict[str, Any] | None] = [reused.get(key) for key in plan]
    jobs = [(i, (name, k, s, doc)) for i, (name, k, s) in enumerate(plan) if results[i] is None]
    bar = tqdm(total=len(plan), initial=len(plan) - len(jobs), desc=f"eval {cfg.policy}", unit="trial",
               disable=not progress, dynamic_ncols=True, file=sys.stderr)

    def done(i: int, trial: dict[str, Any]) -> None:
        results[i] = trial
        if out is not None:
            _write_document(out, EvalResult(cfg, [r for r in results if r is not None], model, model_doc,
                                            environment), complete=False)
        bar.set_postfix_str(_running_rate(results), refresh=False)
        bar.update(1)
        if on_trial is not None:
            on_trial(trial)

    try:
        if workers <= 1 or len(jobs) <= 1:
            for i, job in jobs:
                done(i, _trial_job(job))
        else:
            ctx = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = {pool.submit(_trial_job, job): i for i, job in jobs}
                try:
                    for fut in concurrent.futures.as_completed(futures):
                        done(futures[fut], fut.result())
                except BaseException:
                    for fut in futures:
                        fut.cancel()
                    pool.shutdown(wait=True)  # the trials already running finish: keep them
                    for fut, i in futures.items():
                        if results[i] is None and fut.done() and not fut.cancelled() and fut.exception() is None:
                            done(i, fut.result())
                    raise
    finally:
        bar.close()
        if cfg.episodes_dir is not None:
            for scratch in Path(cfg.episodes_dir).glob(".vitac-eval-*"):
                try:
                    scratch.rmdir()  # only when empty: a failed trial's leftovers stay for inspection
                except OSError:
                    pass
    result = EvalResult(cfg, [r for r in results if r is not None], model, model_doc, environment)
    if out is not None:
        _write_document(out, result, complete=True)
    return result


def _write_document(path: str | Path, result: EvalResult, complete: bool) -> None:
    """``result``'s document at ``path`` with ``complete``, written atomically and fsynced (a checkpoint)."""
    write_text_atomic(path, json.dumps({**result.to_dict(), "complete": complete}, indent=1), make_parents=True)


def _running_rate(results: Sequence[dict[str, Any] | None]) -> str:
    done = [r for r in results if r is not None]
    k = sum(r["outcome"] == Outcome.SUCCESS.value for r in done)
    return f"success {k}/{len(done)}"
