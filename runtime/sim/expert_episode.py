"""One closed-loop expert episode on the simulator: the 30 Hz loop, its recording and its outcome.

One episode (:func:`run_expert_episode`): the environment of the engine the
:class:`~vitac.runtime.sim.sim_config.SimConfig` names (:func:`make_environment`: the geometric
:class:`~vitac.runtime.sim.env.SimEnvironment` or the physics engine's
:class:`~vitac.runtime.sim.mujoco.env.MujocoEnvironment`, the switch
:class:`~vitac.runtime.control.plant.SimPlant` uses) at its servo rate (250 Hz), with the
expert settings of that engine (:func:`~vitac.runtime.sim.expert_config.expert_config_for`),
and every 1/30 s:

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
collides, when a joint target comes closer than the expert's ``safety_margin_m`` in the
controller's capsule model (a collision: the deployed controller would fault there; checked
before the target is streamed), or at ``max_duration_s`` (still holding: early stopping).
The outcome is classified by :mod:`vitac.runtime.evaluation.outcome` from the truth
(furthest arc reached while holding, final arc, where the grasp was lost);
:func:`~vitac.runtime.sim.collect.collect_episode` stores it in the file and labels it.

Gripper convention: the expert commands opening 0 for both grippers (squeeze), the
simulated fingers stop on the object, so ``/observations/gripper`` reads the object's
thickness while ``/action`` holds 0.

Determinism: the simulator draws from the episode seed and the expert from
:func:`~vitac.runtime.sim.seeds.expert_seed` of it, so a seed gives the same episode.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.evaluation.outcome import TrialResult, evaluate_trial
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.kinematics.collision import CollisionModel
from vitac.runtime.sim.env import SimEnvironment
from vitac.runtime.sim.expert import TactileServoExpert
from vitac.runtime.sim.expert_config import ExpertConfig, expert_config_for
from vitac.runtime.sim.objects import ObjectPreset
from vitac.runtime.sim.seeds import expert_seed
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.spaces import cartesian_vector, joint_vector
from vitac.runtime.tactile import TactilePad

__all__ = ["EpisodeRun", "run_expert_episode", "expert_parameters", "shared_kinematics", "make_environment"]

#: Extra time past the slowest expected trace before a run counts as stalled [s].
_TIMEOUT_MARGIN_S = 5.0

_KINEMATICS: YumiKinematics | None = None
_COLLISION: dict[int, tuple[YumiKinematics, CollisionModel]] = {}   # id -> (kinematics kept alive, model)


def shared_kinematics() -> YumiKinematics:
    """One YumiKinematics per process (Pinocchio model building is the slow part)."""
    global _KINEMATICS
    if _KINEMATICS is None:
        _KINEMATICS = YumiKinematics()
    return _KINEMATICS


def _collision_model(kinematics: YumiKinematics) -> CollisionModel:
    """One capsule model per kinematics instance (the controller's, table at ``z = 0``)."""
    if id(kinematics) not in _COLLISION:
        _COLLISION[id(kinematics)] = (kinematics, CollisionModel(kinematics))
    return _COLLISION[id(kinematics)][1]


def make_environment(object_name: str | ObjectPreset, seed: int, config: SimConfig,
                     kinematics: YumiKinematics) -> Any:
    """The environment of the engine ``config.engine`` names (``geometric`` or ``mujoco``).

    Raises:
        SimError: the MuJoCo engine without its extra (names it), an unknown object, IK failure.
    """
    if config.engine == "mujoco":
        from vitac.runtime.sim.mujoco.env import MujocoEnvironment

        return MujocoEnvironment(object_name, seed, config, kinematics)
    return SimEnvironment(object_name, seed, config, kinematics)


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


def _interpolate_and_step(env: Any, q_from: np.ndarray, q_to: np.ndarray, t_end: float) -> None:
    """Stream joint targets linearly from ``q_from`` to ``q_to`` at the servo rate until ``t_end`` [s]."""
    period = env.servo_period
    n = max(1, int(math.ceil((t_end - env.time_s) / period - 1e-6)))
    velocity = (q_to - q_from) / (n * period)
    for i in range(1, n + 1):
        env.robot.command_joints(q_from + (q_to - q_from) * (i / n), velocity)
        env.step_servo()


def run_expert_episode(object_name: str | ObjectPreset, seed: int, *, config: SimConfig | None = None,
                       expert_config: ExpertConfig | None = None, writer: Any = None,
                       record_top: bool = True, max_duration_s: float | None = None,
                       kinematics: YumiKinematics | None = None, trial_name: str = "") -> EpisodeRun:
    """Run the scripted expert closed-loop for one episode (module docstring for the loop).

    Args:
        object_name: object preset.
        seed: the episode seed (simulator layout and noise; the expert's draws derive from it).
        config: simulator configuration (image sizes, ``engine``).
        expert_config: expert parameters (default: the engine's for the object's kind,
            :func:`expert_config_for`).
        writer: an open :class:`~vitac.runtime.episode.EpisodeWriter` to record into, or None.
        record_top: render the top camera (needed when recording; the expert does not use it).
        max_duration_s: time limit [s]; default ``(L - s_0) / min speed + 5 s``.
        kinematics: shared :class:`YumiKinematics` (default: one per process).
        trial_name: object name recorded in the trial (default ``object_name``).

    Returns:
        :class:`EpisodeRun` (the writer is left open; the caller stores the outcome and closes).
    """
    config = config if config is not None else SimConfig()
    kin = kinematics if kinematics is not None else shared_kinematics()
    env = make_environment(object_name, seed, config, kin)
    try:
        preset = env.preset
        expert_config = expert_config if expert_config is not None else expert_config_for(config.engine, preset.kind)
        reference = env.tactile_reference()           # the untouched gel, as a teleoperation station captures it
        extractor = ContactExtractor(reference=reference)
        expert = TactileServoExpert(env.pad, env.transform_pad_to_tcp, expert_config, extractor)
        gripper_cmd = np.zeros(2)
        expert.reset(expert_seed(seed), env.tcp_poses(), gripper_cmd, env.p0, preset.length_m)
        if writer is not None:
            writer.set_tactile_reference(reference)
        fps = expert_config.fps
        if max_duration_s is None:
            max_duration_s = ((preset.length_m - config.start_arc_length_m) / expert_config.speed_mps[0]
                              + _TIMEOUT_MARGIN_S)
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
        margin = expert_config.safety_margin_m
        safety = _collision_model(kin) if margin is not None else None
        unsafe: str | None = None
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
            if safety is not None:
                report = safety.check(q_new)
                if report.distance_m < margin:
                    unsafe = (f"collision: the controller's capsule check would stop this target: {report.pair[0]} "
                              f"{1e3 * report.distance_m:.1f} mm from {report.pair[1]} (margin {1e3 * margin:.0f} mm)")
                    if writer is not None:
                        writer.add_event(t_frame, "collision", unsafe, pair=list(report.pair),
                                         clearance_m=report.distance_m)
                    end_reason = unsafe
                    break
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
                               collision=truth.collision is not None or unsafe is not None, lost_at_arc_m=lost_at,
                               duration_s=frames / fps, reason=end_reason,
                               completed_at_s=None if stop_frame is None else stop_frame / fps)
        details = {"max_arc_reached_m": max_arc, "final_arc_m": truth.arc_length_m, "length_m": preset.length_m,
                   "lost_at_arc_m": lost_at, "collision": truth.collision or unsafe, "event": truth.event,
                   "stop_time_s": None if stop_frame is None else stop_frame / fps, "ik_failures": ik_failures,
                   "final_offset_m": None if math.isnan(truth.offset_m) else truth.offset_m,
                   "expert": expert.parameters()}
        if writer is not None:
            writer.add_event(frames / fps, "end", end_reason, outcome=trial.outcome.value)
        return EpisodeRun(trial=trial, frames=frames, details=details)
    finally:
        env.close()  # its renderers now, not at a garbage collection


def expert_parameters(seed: int, length_m: float, expert_config: ExpertConfig | None = None) -> dict:
    """The expert's sampled imperfection for episode ``seed`` (what :func:`run_expert_episode` will draw)."""
    expert = TactileServoExpert(TactilePad(), np.eye(4), expert_config, ContactExtractor())
    eye = np.eye(4)
    expert.reset(expert_seed(seed), {"left": eye, "right": eye}, np.zeros(2), np.zeros(3), length_m)
    return expert.parameters()
