"""Expert demonstrations on the simulator: the 30 Hz collection loop, episode files, outcome trials.

One episode (:func:`run_expert_episode`): a :class:`~vitac.runtime.sim.env.SimEnvironment`
at its servo rate (250 Hz), and every 1/30 s:

0. the untouched gel's tactile frame is the contact extractor's reference (as a real
   station captures it before grasping) and is stored in the file
   (``/calibration/tactile_reference``), so labels use the same extraction as the expert
   and the deployed controller;
1. read both cameras (top, tactile) and the robot state; ``ee_pose`` by forward kinematics
   of the measured joints, ``qpos`` the cartesian state vector (paper section V-A);
2. the :class:`~vitac.runtime.sim.expert.TactileServoExpert` decides the right TCP target
   from the rendered tactile image (the stop from the simulator's truth: its "eyes");
3. IK (:meth:`YumiKinematics.solve_ik`, warm-started from the last joint targets; the left
   arm keeps its joints) gives the joint targets, streamed to the simulated robot by linear
   interpolation at the servo rate with the interpolation's velocity as feed-forward (as a
   teleoperation leader streams; the deployment runtime uses Ruckig instead);
4. the frame is recorded: images, measured state (both spaces), the commanded action as the
   cartesian 16-vector (``/action``, ``/action_raw/cartesian``) and in joint space
   (``/action_raw/joint``: IK solution + gripper commands), and the simulator's truth
   (``/sim/*``: arc length, offset, true contact pixel, ``completion_true = s / L``,
   holding...; plus the expert's ``expert_stopped``, ``expert_completion`` and the IK
   residual ``ik_position_error_m``).

The episode ends ``hold_s`` after the expert's stop, when the grasp is lost or the robot
collides, or at ``max_duration_s`` (still holding: early stopping). The outcome is classified
by :mod:`vitac.runtime.evaluation.outcome` from the truth (furthest arc reached while holding, final arc,
where the grasp was lost) and stored in the file, which is then labelled
(:func:`vitac.runtime.labeller.label_episode`, :func:`~vitac.runtime.episode.write_labels`).

Gripper convention: the expert commands opening 0 for both grippers (squeeze), the
simulated fingers stop on the object, so ``/observations/gripper`` reads the object's
thickness while ``/action`` holds 0.

Determinism: every random draw comes from the episode seed, which derives stably from
``(seed, object, episode index)`` (:func:`episode_seed`): the same call writes identical
arrays (only the file's creation-time attribute differs).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import math
import multiprocessing
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.errors import InputError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.evaluation.outcome import TrialResult, evaluate_trial
from vitac.runtime.sim.env import SimEnvironment
from vitac.runtime.sim.expert import ExpertConfig, TactileServoExpert
from vitac.runtime.sim.objects import SEEN_OBJECTS, UNSEEN_OBJECTS, ObjectPreset, get_preset
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.spaces import cartesian_vector, joint_vector
from vitac.runtime.tactile import TactilePad
from vitac.runtime.transforms import matrix_to_pose

__all__ = ["EpisodeRun", "episode_seed", "expert_seed", "expert_parameters", "sim_config_for", "run_expert_episode", "collect_episode", "collect",
           "evaluate_expert", "episode_filename"]

log = logging.getLogger(__name__)

#: Stable object order for seed derivation (adding presets never changes existing seeds).
_OBJECT_ORDER: tuple[str, ...] = SEEN_OBJECTS + UNSEEN_OBJECTS
#: Extra time past the slowest expected trace before a run counts as stalled [s].
_TIMEOUT_MARGIN_S = 5.0

_KINEMATICS: YumiKinematics | None = None


def _kinematics() -> YumiKinematics:
    """One YumiKinematics per process (Pinocchio model building is the slow part)."""
    global _KINEMATICS
    if _KINEMATICS is None:
        _KINEMATICS = YumiKinematics()
    return _KINEMATICS


def episode_seed(seed: int, object_name: str, index: int) -> int:
    """The episode seed derived stably from the base ``seed``, the object and the episode index.

    ``SeedSequence([seed, object_id, index])``, ``object_id`` the object's position in
    ``SEEN_OBJECTS + UNSEEN_OBJECTS`` (a CRC32 of the name for other presets), so an
    episode's seed does not depend on which other objects are collected with it.
    """
    if index < 0 or seed < 0:
        raise InputError("seed/index", "non-negative integers", f"seed={seed}, index={index}")
    oid = _OBJECT_ORDER.index(object_name) if object_name in _OBJECT_ORDER else 1000 + zlib.crc32(object_name.encode())
    return int(np.random.SeedSequence([int(seed), oid, int(index)]).generate_state(1)[0])


def expert_seed(seed: int) -> int:
    """The expert's seed for an episode seed (decorrelated from the simulator's own draws)."""
    return int(np.random.SeedSequence([int(seed), 0xE]).generate_state(1)[0])


def expert_parameters(seed: int, length_m: float, expert_config: ExpertConfig | None = None) -> dict:
    """The expert's sampled imperfection for episode ``seed`` (what :func:`run_expert_episode` will draw)."""
    expert = TactileServoExpert(TactilePad(), np.eye(4), expert_config, ContactExtractor())
    eye = np.eye(4)
    expert.reset(expert_seed(seed), {"left": eye, "right": eye}, np.zeros(2), np.zeros(3), length_m)
    return expert.parameters()


def episode_filename(object_name: str, index: int) -> str:
    """``<object>_<index:03d>.hdf5``."""
    return f"{object_name}_{index:03d}.hdf5"


def sim_config_for(image_size: int = 480, tactile_size: int | None = None, base: SimConfig | None = None) -> SimConfig:
    """A :class:`SimConfig` rendering the top camera at ``image_size`` and the tactile image at ``tactile_size``.

    Args:
        image_size: top image side [px].
        tactile_size: tactile image side [px] (default ``image_size``); the pad's metric extent is kept.
        base: configuration to start from (default :class:`SimConfig`).
    """
    base = base if base is not None else SimConfig()
    t = int(tactile_size if tactile_size is not None else image_size)
    pad: TactilePad = base.pad.resized(t, t)
    return base.model_copy(update={"pad": pad, "top_size_px": (int(image_size), int(image_size))})


@dataclasses.dataclass
class EpisodeRun:
    """What one expert run produced.

    Attributes:
        trial: the classified :class:`TrialResult`.
        frames: number of 30 Hz frames.
        details: JSON-friendly facts behind the classification (arcs, event, stop time...).
        path: the episode file, when one was written.
    """

    trial: TrialResult
    frames: int
    details: dict[str, Any]
    path: Path | None = None


def _interpolate_and_step(env: SimEnvironment, q_from: np.ndarray, q_to: np.ndarray, t_end: float) -> None:
    """Stream joint targets linearly from ``q_from`` to ``q_to`` at the servo rate until ``t_end`` [s]."""
    period = env.servo_period
    n = max(1, int(math.ceil((t_end - env.time_s) / period - 1e-6)))
    velocity = (q_to - q_from) / (n * period)
    for i in range(1, n + 1):
        env.robot.command_joints(q_from + (q_to - q_from) * (i / n), velocity)
        env.step_servo()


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


def run_expert_episode(object_name: str | ObjectPreset, seed: int, *, config: SimConfig | None = None,
                       expert_config: ExpertConfig | None = None, writer: Any = None,
                       record_top: bool = True, max_duration_s: float | None = None,
                       kinematics: YumiKinematics | None = None, trial_name: str = "") -> EpisodeRun:
    """Run the scripted expert closed-loop for one episode (module docstring for the loop).

    Args:
        object_name: object preset.
        seed: the episode seed (simulator layout and noise; the expert's draws derive from it).
        config: simulator configuration (image sizes).
        expert_config: expert parameters.
        writer: an open :class:`~vitac.runtime.episode.EpisodeWriter` to record into, or None.
        record_top: render the top camera (needed when recording; the expert does not use it).
        max_duration_s: time limit [s]; default ``(L - s_0) / min speed + 5 s``.
        kinematics: shared :class:`YumiKinematics` (default: one per process).
        trial_name: object name recorded in the trial (default ``object_name``).

    Returns:
        :class:`EpisodeRun` (the writer is left open; the caller stores the outcome and closes).
    """
    config = config if config is not None else SimConfig()
    expert_config = expert_config if expert_config is not None else ExpertConfig()
    kin = kinematics if kinematics is not None else _kinematics()
    env = SimEnvironment(object_name, seed, config, kin)
    preset = env.preset
    reference = env.tactile_reference()           # the untouched gel, as a teleoperation station captures it
    extractor = ContactExtractor(reference=reference)
    expert = TactileServoExpert(env.pad, env.transform_pad_to_tcp, expert_config, extractor)
    gripper_cmd = np.zeros(2)
    expert.reset(expert_seed(seed), env.tcp_poses(), gripper_cmd, env.p0, preset.length_m)
    if writer is not None:
        writer.set_tactile_reference(reference)
    fps = expert_config.fps
    if max_duration_s is None:
        max_duration_s = (preset.length_m - config.start_arc_length_m) / expert_config.speed_mps[0] + _TIMEOUT_MARGIN_S
    n_max = int(math.ceil(max_duration_s * fps))
    env.robot.command_grippers(gripper_cmd)
    q_cmd = env.q_start.copy()
    truth = env.truth()
    max_arc = truth.arc_length_m
    lost_at: float | None = None
    ik_failures = 0
    stop_frame: int | None = None
    end_reason = "time limit reached while holding"
    frames = 0
    hold_frames = int(round(expert_config.hold_s * fps))
    for k in range(n_max):
        t_frame = k / fps
        tactile = env.cameras["tactile"].read().image
        state = env.robot.read_state()
        cmd = expert.step(tactile, truth.arc_length_m, t_frame)
        ik = kin.solve_ik({"right": cmd.transform_tcp_to_world["right"]}, q_cmd)
        if not ik.success:
            ik_failures += 1
            if writer is not None:
                writer.add_event(t_frame, "ik", "IK did not converge", position_error_m=ik.position_error_m,
                                 rotation_error_rad=ik.rotation_error_rad)
        q_new = ik.q
        if writer is not None:
            ee = kin.ee_pose(state.joint_positions)
            top = env.cameras["top"].read().image if record_top else np.zeros((16, 16, 3), np.uint8)
            sim = truth.to_dict()
            sim.update(expert_stopped=float(cmd.stopped), expert_completion=cmd.completion,
                       ik_position_error_m=ik.position_error_m)
            writer.append(top=top, tactile=tactile, ee_pose=ee, joint_positions=state.joint_positions,
                          gripper=state.gripper, qpos=cartesian_vector(ee, state.gripper), action=cmd.action,
                          action_cartesian=cmd.action, action_joint=joint_vector(q_new, gripper_cmd),
                          timestamp=t_frame, sim=sim)
        frames += 1
        if cmd.stopped and stop_frame is None:
            stop_frame = k
            if writer is not None:
                writer.add_event(t_frame, "expert_stop", "the expert saw the end and stopped",
                                 arc_length_m=truth.arc_length_m, remaining_m=preset.length_m - truth.arc_length_m)
        _interpolate_and_step(env, q_cmd, q_new, (k + 1) / fps)
        q_cmd = q_new
        truth = env.truth()
        if truth.collision is not None:
            end_reason = f"collision: {truth.event}"
            break
        if not truth.holding:
            lost_at = truth.arc_length_m
            end_reason = f"grasp lost: {truth.event}"
            break
        max_arc = max(max_arc, truth.arc_length_m)
        if stop_frame is not None and k - stop_frame >= hold_frames:
            end_reason = "expert stopped at the end"
            break
    trial = evaluate_trial(trial_name or env.preset.name, seed, max_arc_reached_m=max_arc,
                           final_arc_m=truth.arc_length_m, length_m=preset.length_m,
                           holding_at_end=truth.holding and lost_at is None,
                           collision=truth.collision is not None, lost_at_arc_m=lost_at,
                           duration_s=frames / fps, reason=end_reason,
                           completed_at_s=None if stop_frame is None else stop_frame / fps)
    details = {"max_arc_reached_m": max_arc, "final_arc_m": truth.arc_length_m, "length_m": preset.length_m,
               "lost_at_arc_m": lost_at, "collision": truth.collision, "event": truth.event,
               "stop_time_s": None if stop_frame is None else stop_frame / fps, "ik_failures": ik_failures,
               "final_offset_m": None if math.isnan(truth.offset_m) else truth.offset_m,
               "expert": expert.parameters()}
    if writer is not None:
        writer.add_event(frames / fps, "end", end_reason, outcome=trial.outcome.value)
    return EpisodeRun(trial=trial, frames=frames, details=details)


def collect_episode(object_name: str, seed: int, out_dir: str | Path, image_size: int = 480,
                    tactile_size: int | None = None, *, index: int | None = None, base_seed: int | None = None,
                    expert_config: ExpertConfig | None = None, overwrite: bool = False, label: bool = True,
                    filename: str | None = None, tactile_codec: str = "png", length_jitter: float = 0.0) -> Path:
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

    Raises:
        EpisodeError: the file exists and ``overwrite`` is false.
        LabelError: the episode could not be labelled (no contact on any frame).
    """
    from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter, write_labels
    from vitac.runtime.labeller import label_episode

    preset = traced_preset(object_name, seed, length_jitter)
    config = sim_config_for(image_size, tactile_size)
    expert_config = expert_config if expert_config is not None else ExpertConfig()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = filename or (episode_filename(object_name, index) if index is not None else f"{object_name}_s{seed}.hdf5")
    path = out_dir / name
    kin = _kinematics()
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
    name, index, ep_seed, base_seed, out_dir, image_size, tactile_size, overwrite, label, codec, jitter = job
    path = collect_episode(name, ep_seed, out_dir, image_size, tactile_size, index=index, base_seed=base_seed,
                           overwrite=overwrite, label=label, tactile_codec=codec, length_jitter=jitter)
    from vitac.runtime.episode import Episode

    with Episode.open(path) as ep:
        outcome = ep.outcome or {}
    return str(path), outcome


def _eval_job(job: tuple) -> dict:
    name, index, ep_seed, image_size, tactile_size = job
    config = sim_config_for(image_size, tactile_size)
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
            progress: bool = True, tactile_codec: str = "png",
            length_jitter: float = 0.0) -> tuple[list[Path], list[TrialResult]]:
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

    Returns:
        (episode paths, their trial results), in (object, index) order. Failed demonstrations
        are kept (labelled with their outcome); filter on ``Episode.outcome`` to train on
        successes only.
    """
    traced_preset(objects[0] if objects else "cable", 0, length_jitter)  # a bad fraction fails before any work
    jobs = [(n, i, s, seed, str(out_dir), image_size, tactile_size, overwrite, label, tactile_codec, length_jitter)
            for n, i, s in _jobs(objects, episodes, seed)]
    results = _map(_collect_job, jobs, workers, progress, "collect")
    paths = [Path(p) for p, _ in results]
    trials = [TrialResult.from_dict(o) for _, o in results]
    return paths, trials


def evaluate_expert(objects: Sequence[str], episodes: int, seed: int = 0, *, image_size: int = 128,
                    tactile_size: int | None = None, workers: int = 1, progress: bool = True) -> list[TrialResult]:
    """Run the expert closed-loop ``episodes`` times per object (no files) and classify each trial.

    The seeds are those :func:`collect` uses, so a trial here is the same episode as the
    collected file of the same (seed, object, index) and image sizes.
    """
    jobs = [(n, i, s, image_size, tactile_size) for n, i, s in _jobs(objects, episodes, seed)]
    return [TrialResult.from_dict(d) for d in _map(_eval_job, jobs, workers, progress, "expert-eval")]
