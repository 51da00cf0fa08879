"""Collecting expert demonstrations on the simulator: labelled episode files and outcome trials, one or in batches.

:func:`collect_episode` runs one expert episode
(:func:`~vitac.runtime.sim.expert_episode.run_expert_episode`, whose module describes the
30 Hz loop and what each frame records) into an episode file, stores the outcome classified
by :mod:`vitac.runtime.evaluation.outcome` from the truth (furthest arc reached while
holding, final arc, where the grasp was lost), and labels the file
(:func:`vitac.runtime.labeller.label_episode`, :func:`~vitac.runtime.episode.write_labels`).
:func:`collect` does that for ``episodes`` demonstrations per object, in parallel processes
when asked; :func:`evaluate_expert` runs the same episodes without files and classifies them.

Determinism: every random draw comes from the episode seed, which derives stably from
``(seed, object, episode index)`` (:func:`~vitac.runtime.sim.seeds.episode_seed`): the same
call writes identical arrays (only the file's creation-time attribute differs).
"""
from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.errors import InputError
from vitac.runtime.evaluation.outcome import TrialResult
from vitac.runtime.sim.expert_config import ExpertConfig, expert_config_for
from vitac.runtime.sim.expert_episode import expert_parameters, run_expert_episode, shared_kinematics
from vitac.runtime.sim.objects import ObjectPreset, get_preset
from vitac.runtime.sim.seeds import episode_seed
from vitac.runtime.sim.sim_config import sim_config_for
from vitac.runtime.transforms import matrix_to_pose

__all__ = ["traced_preset", "collect_episode", "collect", "evaluate_expert", "episode_filename"]

log = logging.getLogger(__name__)


def episode_filename(object_name: str, index: int) -> str:
    """``<object>_<index:03d>.hdf5``."""
    return f"{object_name}_{index:03d}.hdf5"


def traced_preset(object_name: str, seed: int, length_jitter: float = 0.0) -> ObjectPreset:
    """The preset of one demonstration, its traced length shortened by up to ``length_jitter``.

    ``L = L_0 (1 - u · length_jitter)`` with ``u ~ U[0, 1)`` drawn from the episode seed (a
    stream of its own, so the layout and the expert are those of the un-jittered episode).
    This is where the holding gripper grasps along the object: a lab's demonstrations trace
    segments of varying length. Only shorter: the presets' lengths already fill YuMi's
    reachable corridor. Off by default. Measured with the ``small`` policy at 96 px
    (docs/evaluation.md): trained on fixed lengths its completion is, in effect, distance
    travelled over the object's usual length (on the 0.36 m rope it lags the truth by
    0.36/0.39); trained with 0.15 jitter it does not learn to see the end either and stops
    at the *mean* demonstrated length instead (seen objects: 40/50 early stops).

    Raises:
        InputError: ``length_jitter`` outside [0, 0.5].
    """
    preset = get_preset(object_name)
    if not 0.0 <= length_jitter <= 0.5:
        raise InputError("length_jitter", "a fraction in [0, 0.5]", repr(length_jitter))
    if length_jitter == 0.0:
        return preset
    u = float(np.random.default_rng(np.random.SeedSequence([int(seed), 0x4C454E])).random())
    return preset.model_copy(update={"length_m": preset.length_m * (1.0 - u * length_jitter)})


def collect_episode(object_name: str, seed: int, out_dir: str | Path, image_size: int = 480,
                    tactile_size: int | None = None, *, index: int | None = None, base_seed: int | None = None,
                    expert_config: ExpertConfig | None = None, overwrite: bool = False, label: bool = True,
                    filename: str | None = None, tactile_codec: str = "png", length_jitter: float = 0.0,
                    engine: str = "geometric") -> Path:
    """Simulate, record, classify and label one expert demonstration; returns the episode file.

    Args:
        object_name: object preset.
        seed: the episode seed (see :func:`episode_seed`).
        out_dir: output directory (created).
        image_size: top image side [px].
        tactile_size: tactile image side [px] (default ``image_size``).
        index, base_seed: the episode's index and the collection's base seed (stored in the
            metadata for provenance).
        expert_config: expert parameters.
        overwrite: replace an existing file.
        label: write contact/completion labels after closing.
        filename: file name (default ``<object>_<seed>.hdf5`` or :func:`episode_filename`).
        tactile_codec: ``"png"`` (lossless, the episode file's default: labels exactly
            recomputable) or ``"jpeg"`` (about 10x smaller tactile frames at 480 px; the labels then
            come from the decoded JPEG frames).
        length_jitter: shorten the traced length by up to this fraction (:func:`traced_preset`).
        engine: simulator engine, ``geometric`` or ``mujoco`` (``SimConfig.engine``); the
            expert's defaults are that engine's for the object's kind (:func:`expert_config_for`).

    Raises:
        EpisodeError: the file exists and ``overwrite`` is false.
        LabelError: the episode could not be labelled (no contact on any frame).
    """
    from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter, write_labels
    from vitac.runtime.labeller import label_episode

    preset = traced_preset(object_name, seed, length_jitter)
    config = sim_config_for(image_size, tactile_size).model_copy(update={"engine": engine})
    expert_config = expert_config if expert_config is not None else expert_config_for(engine, preset.kind)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = filename or (episode_filename(object_name, index) if index is not None else f"{object_name}_s{seed}.hdf5")
    path = out_dir / name
    kin = shared_kinematics()
    extra = {
        "tactile_pad": config.pad.model_dump(mode="json"),
        "transform_pad_to_tcp": matrix_to_pose(kin.transform_pad_to_tcp("right")).tolist(),
        "contact": ContactExtractor().config.model_dump(mode="json"),
        "preset": preset.model_dump(mode="json"),
        "expert": expert_parameters(seed, preset.length_m, expert_config),
        "seed": int(seed), "base_seed": base_seed, "index": index,
        "sim_config": config.model_dump(mode="json"),
        "source": "vitac.runtime.sim.collect (scripted tactile-servo expert)",
    }
    meta = EpisodeMeta(fps=expert_config.fps, sim=True, object=preset.name, object_kind=preset.kind,
                       state_space="cartesian", notes="scripted tactile-servo expert demonstration (simulator)",
                       extra=extra)
    with EpisodeWriter(path, meta, tactile=tactile_codec, overwrite=overwrite) as writer:
        run = run_expert_episode(preset, seed, config=config, expert_config=expert_config, writer=writer,
                                 kinematics=kin, trial_name=preset.name)
        writer.set_outcome({**run.trial.to_dict(), **run.details, "classifier": "vitac.runtime.evaluation.outcome"})
    if label:
        with Episode.open(path) as episode:
            labels = label_episode(episode)
        write_labels(path, labels)
    return path


# ---------------------------------------------------------------------- batches
def _jobs(objects: Sequence[str], episodes: int, seed: int) -> list[tuple[str, int, int]]:
    for name in objects:
        get_preset(name)
    if episodes < 1:
        raise InputError("episodes", ">= 1", repr(episodes))
    return [(name, i, episode_seed(seed, name, i)) for name in objects for i in range(episodes)]


def _collect_job(job: tuple) -> tuple[str, dict]:
    name, index, ep_seed, base_seed, out_dir, image_size, tactile_size, overwrite, label, codec, jitter, engine = job
    path = collect_episode(name, ep_seed, out_dir, image_size, tactile_size, index=index, base_seed=base_seed,
                           overwrite=overwrite, label=label, tactile_codec=codec, length_jitter=jitter,
                           engine=engine)
    from vitac.runtime.episode import Episode

    with Episode.open(path) as ep:
        outcome = ep.outcome or {}
    return str(path), outcome


def _eval_job(job: tuple) -> dict:
    name, index, ep_seed, image_size, tactile_size, engine = job
    config = sim_config_for(image_size, tactile_size).model_copy(update={"engine": engine})
    run = run_expert_episode(name, ep_seed, config=config, record_top=False)
    return {**run.trial.to_dict(), "index": index}


def _map(fn, jobs: list, workers: int, progress: bool, desc: str) -> list:
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=desc, unit="ep", disable=not progress, dynamic_ncols=True)
    results: list = [None] * len(jobs)
    try:
        if workers <= 1:
            for i, job in enumerate(jobs):
                results[i] = fn(job)
                bar.update(1)
        else:
            ctx = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
                for fut in concurrent.futures.as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
    finally:
        bar.close()
    return results


def collect(out_dir: str | Path, objects: Sequence[str], episodes: int, seed: int = 0, *, image_size: int = 480,
            tactile_size: int | None = None, workers: int = 1, overwrite: bool = False, label: bool = True,
            progress: bool = True, tactile_codec: str = "png", length_jitter: float = 0.0,
            engine: str = "geometric") -> tuple[list[Path], list[TrialResult]]:
    """Collect ``episodes`` demonstrations per object into ``out_dir`` (files ``<object>_<i:03d>.hdf5``).

    Args:
        out_dir: output directory (created).
        objects: object presets.
        episodes: demonstrations per object.
        seed: base seed (per-episode seeds: :func:`episode_seed`).
        image_size: top image side [px]; tactile_size: tactile side [px] (default ``image_size``).
        workers: parallel processes (1 = in this process).
        overwrite: replace existing files.
        label: label each file after writing.
        progress: show a tqdm progress bar (stderr).
        tactile_codec: tactile image codec (:func:`collect_episode`).
        length_jitter: shorten each traced length by up to this fraction (:func:`traced_preset`).
        engine: simulator engine (``geometric`` or ``mujoco``).

    Returns:
        (episode paths, their trial results), in (object, index) order. Failed demonstrations
        are kept (labelled with their outcome); filter on ``Episode.outcome`` to train on
        successes only.
    """
    traced_preset(objects[0] if objects else "cable", 0, length_jitter)  # a bad fraction fails before any work
    jobs = [(n, i, s, seed, str(out_dir), image_size, tactile_size, overwrite, label, tactile_codec, length_jitter,
             engine) for n, i, s in _jobs(objects, episodes, seed)]
    results = _map(_collect_job, jobs, workers, progress, "collect")
    paths = [Path(p) for p, _ in results]
    trials = [TrialResult.from_dict(o) for _, o in results]
    return paths, trials


def evaluate_expert(objects: Sequence[str], episodes: int, seed: int = 0, *, image_size: int = 128,
                    tactile_size: int | None = None, workers: int = 1, progress: bool = True,
                    engine: str = "geometric") -> list[TrialResult]:
    """Run the expert closed-loop ``episodes`` times per object (no files) and classify each trial.

    ``engine``: the simulator engine (``geometric`` or ``mujoco``).

    The seeds are those :func:`collect` uses, so a trial here is the same episode as the
    collected file of the same (seed, object, index) and image sizes.
    """
    jobs = [(n, i, s, image_size, tactile_size, engine) for n, i, s in _jobs(objects, episodes, seed)]
    return [TrialResult.from_dict(d) for d in _map(_eval_job, jobs, workers, progress, "expert-eval")]
