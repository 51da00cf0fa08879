"""Every run is data: the subscriber that writes a run's steps and events into its episode file.

One frame per policy step (DESIGN.md "Data: the episode file"): both images, the measured
TCP poses, joints and grippers, the policy state ``qpos``, the action *as executed*
(quaternions renormalised onto the ``qw >= 0`` hemisphere; the measured state where the
source gave none), the joint and Cartesian targets actually streamed, the source's
predictions and the loop's figures in ``/predictions``, and the simulator's ground truth.
Events go into the file's event log. At the end the run's outcome and timing are stored
and the file is closed atomically (an empty run leaves no file).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.control.states import ControllerFault, Fault, FaultKind
from vitac.runtime.control.step_record import RunEvent, StepRecord
from vitac.runtime.control.subscribers import RunSubscriber
from vitac.runtime.episode import EpisodeWriter
from vitac.runtime.errors import VitacError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.transforms import canonical_quaternion

__all__ = ["EpisodeRecorder"]

log = logging.getLogger(__name__)

#: offsets of the two quaternions in a Cartesian state/action vector (``x y z qw qx qy qz`` per arm)
_QUATERNION_OFFSETS = (3, 10)


class EpisodeRecorder(RunSubscriber):
    """Writes a run into an :class:`~vitac.runtime.episode.EpisodeWriter`.

    Args:
        writer: the open episode file.
        kinematics: for the measured TCP poses.
        state_space: the source's space (``cartesian`` actions get their quaternions renormalised).
        episode_id: for log messages.
    """

    def __init__(self, writer: EpisodeWriter, kinematics: YumiKinematics, state_space: str, episode_id: str):
        self.writer, self.kin, self.state_space, self.episode_id = writer, kinematics, state_space, episode_id
        self._last_timestamp: float | None = None
        self._manipulability = np.full(2, np.nan)

    def __len__(self) -> int:
        return len(self.writer)

    def on_event(self, event: RunEvent) -> None:
        try:
            self.writer.add_event(event.time_s, event.kind, event.message, **event.data)
        except VitacError as exc:  # never let recording break the stop path
            log.warning("episode %s: event not recorded: %s", self.episode_id, exc)

    def on_step(self, record: StepRecord) -> None:
        """Append the step's frame.

        Raises:
            ControllerFault: ``internal`` when the file cannot be written (the run stops).
        """
        obs, sa, target = record.observation, record.action, record.target
        if not obs.complete:
            return
        q = np.asarray(obs.robot.joint_positions, float)
        grip = np.asarray(obs.robot.gripper, float)
        grip = np.where(np.isfinite(grip), grip, 0.0)
        state_vec = obs.state_vector
        action = self._executed_action(sa.action if sa is not None else state_vec, state_vec)
        if record.manipulability is not None:
            self._manipulability = np.array([record.manipulability.w["left"], record.manipulability.w["right"]],
                                            float)
        contact = obs.contact
        chunk = None if sa is None else sa.chunk
        stop = np.nan if sa is None or sa.completion is None else (
            sa.stop_completion if np.isfinite(sa.stop_completion) else sa.completion)
        age_top, age_tactile = (obs.now - obs.frames[c].timestamp for c in ("top", "tactile"))
        preds = {"step": float(obs.step), "completion": np.nan if sa is None else sa.completion,
                 "stop_completion": stop,
                 "frame_age_ms": max(age_top, age_tactile) * 1e3,   # the oldest stream's
                 "top_frame_age_ms": age_top * 1e3, "tactile_frame_age_ms": age_tactile * 1e3,
                 "chunk_serial": np.nan if chunk is None else chunk.serial,
                 "chunk_index": np.nan if sa is None else sa.index,
                 "skipped": 0.0 if sa is None else sa.skipped,
                 "inference_latency_ms": np.nan if chunk is None else chunk.latency_s * 1e3,
                 "tcp_speed_requested_mps": np.nan if target is None else target.tcp_speed_mps,
                 "speed_clamped": np.nan if target is None else float(target.clamped),
                 "ik_position_error_m": np.nan if target is None else target.ik_position_error_m,
                 "ik_rotation_error_rad": np.nan if target is None else target.ik_rotation_error_rad,
                 "servo_max_gap_ms": record.max_servo_gap_s * 1e3,
                 "contact_uv_px": (np.array([contact.u, contact.v], float) if contact is not None
                                   else np.full(2, np.nan)),
                 "manipulability": self._manipulability.copy()}
        if sa is not None and sa.extras:
            preds.update(sa.extras)
        extra: dict[str, Any] = {}
        if target is not None:
            extra["action_cartesian"] = np.concatenate([target.ee_pose, target.gripper])
            extra["action_joint"] = np.concatenate([target.q, target.gripper])
            if sa is not None and sa.raw_joint is not None:  # a leader's own joints (teleoperation)
                extra["action_joint"] = np.asarray(sa.raw_joint, float)
        # strictly increasing timestamps, whatever the clock did
        ts = float(obs.time_s) if self._last_timestamp is None else max(float(obs.time_s),
                                                                         self._last_timestamp + 1e-6)
        try:
            self.writer.append(top=obs.frames["top"].image, tactile=obs.frames["tactile"].image,
                               ee_pose=self.kin.ee_pose(q), joint_positions=q, gripper=grip, qpos=state_vec,
                               action=np.where(np.isfinite(action), action, state_vec), timestamp=ts,
                               sim=None if obs.truth is None else obs.truth.to_dict(), predictions=preds, **extra)
        except VitacError as exc:
            raise ControllerFault(Fault(FaultKind.INTERNAL, f"recording failed: {exc}", obs.time_s)) from None
        self._last_timestamp = ts

    def _executed_action(self, action: np.ndarray, state_vec: np.ndarray) -> np.ndarray:
        """The action as executed: Cartesian quaternions renormalised (the state's where degenerate)."""
        action = np.asarray(action, float).copy()
        if self.state_space == "cartesian":
            for off in _QUATERNION_OFFSETS:
                quat = action[off:off + 4]
                if np.all(np.isfinite(quat)) and np.linalg.norm(quat) > 1e-6:
                    action[off:off + 4] = canonical_quaternion(quat)
                else:
                    action[off:off + 4] = state_vec[off:off + 4]
        return action

    def close(self, outcome: dict[str, Any] | None, timing: dict[str, Any]) -> Path | None:
        """Store the outcome and timing and close the file; its path (None: nothing was recorded).

        A file that cannot be closed is abandoned under its partial name (``vitac episode
        recover`` finalises it); never raises.
        """
        try:
            if outcome is not None:
                self.writer.set_outcome({**outcome, "timing": timing})
            if len(self.writer) == 0:
                self.writer.discard()
                return None
            return self.writer.close()
        except Exception as exc:
            log.error("episode %s: could not close the episode file: %s", self.episode_id, exc)
            try:
                return self.writer.abandon()
            except Exception:
                return None
