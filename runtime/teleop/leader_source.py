"""A teleoperation leader as an action source: the operator drives the follower through the tracing loop.

Paper section IV-A: the leader's kinematic model gives the follower's end-effector poses, and
those are the demonstration's actions. Here the leader is one more
:class:`~vitac.runtime.control.action_source.ActionSource`, so the speed clamp (0.4 m/s),
IK, the collision and separation guards, Ruckig, every safety check and the recorder of
autonomous tracing apply unchanged; the action is Cartesian (both TCP poses and grippers),
the leader's own joints (mapped to the follower) go to ``/action_raw/joint``.

- **Engage** (joint leaders, :meth:`LeaderSource.prime`): the run starts only once every
  leader joint is within ``engage_threshold_rad`` of the follower's measured joint; until
  then the arm stays at rest and a warning names the worst joint once a second; past
  ``engage_timeout_s`` the run faults (``leader``). A twist leader engages at once.
- **Ramp-in**: for ``ramp_s`` after engaging the target moves from the follower's measured
  pose to the leader's (position linear, orientation slerp).
- **Deadman**: released, the source gives no action (the loop brings the arm to rest and
  holds it); pressed again, the leader must agree again, then a new ramp-in.
- **Twist leaders** (a 6-DoF device): the commanded TCP velocity of one arm is integrated
  at the policy rate from the measured pose at engage, limited to ``twist_max_mps`` /
  ``twist_max_radps``; the other arm holds.

Operator feedback (paper IV-B): every step, the follower's *measured* manipulability and
the tactile contact go through :class:`~vitac.runtime.teleop.haptic_alerts.HapticAlerts`;
the feedback is sent to the haptic device (or the leader's own motors) and recorded under
``/predictions/haptic_intensity`` and ``haptic_pattern`` with the measured ratios.

There is no completion head: the operator ends the episode.
"""
from __future__ import annotations

import math

import numpy as np

from vitac.runtime.control.action_source import ActionSource, SourceStep
from vitac.runtime.control.chunk_runner import StepAction
from vitac.runtime.control.states import ControllerFault, Fault, FaultKind
from vitac.runtime.control.step_record import Observation, RunEvent
from vitac.runtime.spaces import ARMS, cartesian_vector
from vitac.runtime.teleop.haptic_alerts import PATTERN_CODES, HapticAlerts
from vitac.runtime.teleop.haptics import HapticDevice
from vitac.runtime.teleop.leader import Feedback, Leader, LeaderError, LeaderState
from vitac.runtime.teleop.teleop_config import TeleopConfig
from vitac.runtime.transforms import canonical_quaternion, matrix_to_pose, pose_to_matrix, rotation_about_axis, slerp

__all__ = ["LeaderSource"]


def _blend(start: np.ndarray, goal: np.ndarray, alpha: float) -> np.ndarray:
    """Cartesian 16-vectors: positions and grippers linear, quaternions slerp, at ``alpha`` in [0, 1]."""
    out = start + alpha * (goal - start)
    for off in (3, 10):
        out[off:off + 4] = slerp(start[off:off + 4], goal[off:off + 4], alpha)
    return out


class LeaderSource(ActionSource):
    """The operator's leader behind the action-source interface (module docstring).

    Args:
        leader: a connected :class:`~vitac.runtime.teleop.leader.Leader`.
        kinematics: the YuMi kinematics (forward kinematics of the leader's joints).
        config: teleoperation settings.
        fps: the recording rate [Hz] (paper: 30).
        alerts: the haptic alert rule (None = no operator feedback).
        device: where feedback goes (a :class:`~vitac.runtime.teleop.haptics.HapticDevice`);
            None = the leader's own ``send_feedback``.
        monitor: the manipulability monitor (None = built from the kinematics when ``alerts``).

    Attributes:
        last_state: the newest leader reading (telemetry, the recorder of haptic commands).
        engaged: the follower follows the leader now.
    """

    state_space = "cartesian"
    chunk_size = 1
    episode_source = "teleoperation"

    def __init__(self, leader: Leader, kinematics, config: TeleopConfig | None = None, fps: float = 30.0,
                 alerts: HapticAlerts | None = None, device: HapticDevice | None = None, monitor=None):
        self.leader, self.kin = leader, kinematics
        self.config = config if config is not None else TeleopConfig()
        self.fps = float(fps)
        self.name = f"leader:{leader.name}"
        self.alerts, self.device = alerts, device
        self.monitor = monitor if monitor is not None or alerts is None else kinematics.manipulability_monitor()
        self.feedback_log: list[tuple[float, Feedback]] = []  # (time [s], feedback) of this run
        self._reset()

    # ------------------------------------------------------------------ ActionSource
    def begin(self) -> None:
        self._reset()
        self.leader.start_episode()

    def _reset(self) -> None:
        self.engaged = False
        self.last_state: LeaderState | None = None
        self._ramp_from: np.ndarray | None = None
        self._ramp_t0 = 0.0
        self._waiting_since: float | None = None
        self._last_warning = -math.inf
        self._twist_pose: np.ndarray | None = None
        self.disengagements = 0
        self.feedback_log = []
        if getattr(self, "alerts", None) is not None:
            self.alerts.reset()

    def prime(self, observation: Observation) -> SourceStep:
        state = self._read(observation)
        self._feedback(observation, contact_expected=False)  # keeps the device fed; no contact cue yet
        events = self._try_engage(observation, state)
        return SourceStep(events=events, ready=self.engaged)

    def act(self, observation: Observation) -> SourceStep:
        state = self._read(observation)
        extras = self._feedback(observation)
        if not state.deadman:
            events = ()
            if self.engaged:
                self.engaged, self._waiting_since = False, None
                self.disengagements += 1
                events = (RunEvent("warning", "deadman released: the follower holds", observation.time_s,
                                   {"warning": "deadman"}),)
            return SourceStep(events=events)
        events: tuple[RunEvent, ...] = ()
        if not self.engaged:
            events = self._try_engage(observation, state)
            if not self.engaged:
                return SourceStep(events=events)
        goal = self._goal(observation, state)
        alpha = 1.0 if self.config.ramp_s <= 0 else min(1.0, (observation.now - self._ramp_t0) / self.config.ramp_s)
        action = goal if alpha >= 1.0 else _blend(self._ramp_from, goal, alpha)
        raw = None if state.joints is None else np.concatenate([state.joints, state.grippers])
        sa = StepAction(observation.step, action, float("nan"), None, None, 0, 0, False, raw_joint=raw, extras=extras)
        return SourceStep(sa, events=events)

    def timing(self) -> dict:
        return {"disengagements": self.disengagements}

    # ------------------------------------------------------------------ helpers
    def _feedback(self, observation: Observation, contact_expected: bool = True) -> dict | None:
        """Compute, send and return (for the recorder) this step's operator feedback."""
        if self.alerts is None:
            return None
        reading = self.monitor.update(np.asarray(observation.robot.joint_positions, float))
        c = observation.contact
        fb = self.alerts.update(observation.now, reading.ratio, None if c is None else (float(c.u), float(c.v)),
                                contact_expected)
        try:
            (self.device.send if self.device is not None else self.leader.send_feedback)(fb)
        except LeaderError as exc:
            raise ControllerFault(Fault(FaultKind.LEADER, f"haptic feedback: {exc}", observation.time_s,
                                        {"port": exc.port})) from None
        self.feedback_log.append((observation.now, fb))
        return {"haptic_intensity": np.array([fb.intensity[a] for a in ARMS]),
                "haptic_pattern": np.array([PATTERN_CODES[fb.pattern[a]] for a in ARMS]),
                "manipulability_ratio_measured": np.array([reading.ratio[a] for a in ARMS])}

    def _read(self, observation: Observation) -> LeaderState:
        try:
            state = self.leader.read()
        except LeaderError as exc:
            raise ControllerFault(Fault(FaultKind.LEADER, str(exc), observation.time_s,
                                        {"port": exc.port})) from None
        self.last_state = state
        return state

    def _try_engage(self, observation: Observation, state: LeaderState) -> tuple[RunEvent, ...]:
        """Engage when the leader agrees with the follower (twist leaders at once); warn or fault otherwise."""
        now, cfg = observation.now, self.config
        if not state.deadman:
            return ()
        if state.joints is not None:
            measured = np.asarray(observation.robot.joint_positions, float)
            if self._waiting_since is None:  # first attempt of this engagement: the 2 pi turns
                try:
                    self.leader.align(measured)
                except LeaderError as exc:
                    raise ControllerFault(Fault(FaultKind.LEADER, str(exc), observation.time_s,
                                                {"port": exc.port})) from None
                state = self._read(observation)
            gap = np.abs(np.asarray(state.joints, float) - measured)
            worst = int(np.argmax(gap))
            if gap[worst] > cfg.engage_threshold_rad:
                if self._waiting_since is None:
                    self._waiting_since = now
                arm, joint = ARMS[worst // 7], worst % 7
                message = (f"leader and follower disagree: {arm} joint {joint} differs by {gap[worst]:.2f} rad "
                           f"(engage within {cfg.engage_threshold_rad:g} rad); align the leader")
                if now - self._waiting_since > cfg.engage_timeout_s:
                    raise ControllerFault(Fault(FaultKind.LEADER, message + f"; not aligned within "
                                                f"{cfg.engage_timeout_s:g} s", observation.time_s,
                                                {"joint": worst, "gap_rad": float(gap[worst])}))
                if now - self._last_warning >= 1.0:
                    self._last_warning = now
                    return (RunEvent("warning", message, observation.time_s,
                                     {"warning": "leader_misaligned", "joint": worst, "gap_rad": float(gap[worst])}),)
                return ()
        self.engaged, self._waiting_since = True, None
        self._ramp_from = np.asarray(observation.state_vector, float).copy()
        self._ramp_t0 = now
        self._twist_pose = self._ramp_from.copy()
        return (RunEvent("info", "leader engaged: the follower follows", observation.time_s,
                         {"event": "engaged"}),)

    def _goal(self, observation: Observation, state: LeaderState) -> np.ndarray:
        """The leader's Cartesian 16-vector: FK of its joints, or the integrated twist."""
        if state.joints is not None:
            return cartesian_vector(self.kin.ee_pose(np.asarray(state.joints, float)), np.asarray(state.grippers))
        return self._integrate(state)

    def _integrate(self, state: LeaderState) -> np.ndarray:
        cfg, dt = self.config, 1.0 / self.fps
        twist = np.asarray(state.twist, float)
        v, w = twist[:3], twist[3:]
        vn, wn = float(np.linalg.norm(v)), float(np.linalg.norm(w))
        if vn > cfg.twist_max_mps:
            v = v * cfg.twist_max_mps / vn
        if wn > cfg.twist_max_radps:
            w, wn = w * cfg.twist_max_radps / wn, cfg.twist_max_radps
        pose = self._twist_pose
        off = 0 if state.arm == "left" else 7
        t = pose_to_matrix(pose[off:off + 7])
        t[:3, 3] += v * dt
        if wn > 1e-12:
            t[:3, :3] = rotation_about_axis(w / wn, wn * dt) @ t[:3, :3]
        p = matrix_to_pose(t)
        p[3:] = canonical_quaternion(p[3:])
        pose = pose.copy()
        pose[off:off + 7] = p
        pose[14:16] = state.grippers
        self._twist_pose = pose
        return pose
