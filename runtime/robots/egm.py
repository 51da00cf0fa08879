"""ABB YuMi over EGM (Externally Guided Motion): one UDP channel per arm, joints in degrees.

The controller side runs ``EGMActJoint``/``EGMRunJoint`` on each arm's motion task, sending
``EgmRobot`` feedback every 4 ms (250 Hz) to a UDP port per arm (commonly 6511 left, 6512
right) and applying each ``EgmSensor`` correction it gets back. This backend binds those
ports with ``abb-robot-client``'s :class:`abb_robot_client.egm.EGM` (real protobuf messages),
and maps YuMi's seven axes (``shared/reference/yumi-kinematics.md``):

- EGM ``joints`` carries ABB axes 1-6 = physical joints 1, 2, 3, 4, 5, 6 in [deg];
- physical axis 7 (the third physical joint, ``yumi_joint_7_*``) travels in
  ``externalJoints[0]`` in [deg]; ``abb-robot-client`` does not remap it, we do;
- our vectors are :data:`vitac.runtime.spaces.ARM_JOINT_NAMES` order (1, 2, 7, 3, 4, 5, 6
  per arm) in [rad].

EGM bypasses many controller-side motion checks, so :meth:`EgmRobot.command_joints` clips
every command into the joint limits (minus a margin) and to a maximum step per servo
period before it leaves. Link loss (no feedback for ``feedback_timeout_s``, motors off or
RAPID stopped) shows as ``RobotState.connected = False``; the controller faults on it.
Grippers: over RWS when ``rws_url`` is set (the YuMi SmartGripper's RAPID module must
expose ``gripper_target`` persistent variables per task, see docs/controller.md);
otherwise the grasp is held and :meth:`command_grippers` reports the last known opening.
"""
from __future__ import annotations

import socket
import threading
import time
from typing import ClassVar

import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import ControllerError, InputError, describe_array
from vitac.runtime.robot import Robot, RobotState
from vitac.runtime.spaces import ARMS

__all__ = ["EgmConfig", "EgmRobot", "LinkError", "egm_to_joints", "joints_to_egm", "EGM_JOINT_ORDER"]

#: For one arm: position in our 7-vector (1, 2, 7, 3, 4, 5, 6) of each EGM joint (ABB axes 1-6).
EGM_JOINT_ORDER = (0, 1, 3, 4, 5, 6)
#: Position in our 7-vector of the value EGM carries in externalJoints[0] (physical axis 7).
EGM_EXTERNAL_AXIS = 2


class LinkError(ControllerError):
    """The EGM link to the robot controller is down or never came up."""


def egm_to_joints(joints_deg: np.ndarray, external_deg: np.ndarray | None) -> np.ndarray:
    """One arm's (7,) joints [rad] in our order from EGM's 6 joints and external axis [deg].

    Raises:
        InputError: fewer than 6 joints, or no external axis (axis 7 missing).
    """
    j = np.asarray(joints_deg, dtype=float).reshape(-1)
    if j.size < 6:
        raise InputError("EgmRobot.feedBack.joints", "6 values [deg] (ABB axes 1-6)", describe_array(j))
    e = np.asarray(external_deg if external_deg is not None else [], dtype=float).reshape(-1)
    if e.size < 1:
        raise InputError("EgmRobot.feedBack.externalJoints", "axis 7 of YuMi [deg]", describe_array(e))
    q = np.empty(7)
    q[list(EGM_JOINT_ORDER)] = j[:6]
    q[EGM_EXTERNAL_AXIS] = e[0]
    return np.deg2rad(q)


def joints_to_egm(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """EGM (joints (6,), external (1,)) [deg] of one arm's (7,) joints in our order [rad]."""
    q = np.rad2deg(np.asarray(q, dtype=float).reshape(7))
    return q[list(EGM_JOINT_ORDER)], q[[EGM_EXTERNAL_AXIS]]


class EgmConfig(ConfigModel):
    """The EGM backend's settings (``robot:`` in the daemon's ``robot.yaml``).

    Attributes:
        bind_host: local address the UDP ports bind to ("" = every interface; the robot
            controller's network; 127.0.0.1 for the fake controller).
        ports: arm -> UDP port the robot controller sends that arm's feedback to.
        feedback_timeout_s: no feedback for this long is a lost link [s].
        connect_timeout_s: how long :meth:`EgmRobot.connect` waits for both arms [s].
        servo_period_s: the EGM sample time [s] (4 ms).
        limit_margin_rad: commands are kept this far inside the joint limits [rad].
        max_step_rad: largest joint change one command may make [rad] (per 4 ms: 0.02 rad =
            5 rad/s, above YuMi's joint speeds, so it only catches a runaway command).
        gripper_assumed_m: openings (left, right) reported while there is no RWS gripper
            feedback [m]; the policy's state needs a value (a pinching SmartGripper reads
            about the object's thickness: set it to what the demonstrations recorded).
        rws_url: RWS base URL for the grippers (``http://192.168.125.1``); None = hold.
        rws_user: RWS user name.
        rws_password: RWS password.
    """

    renamed_fields: ClassVar[dict[str, str]] = {
        "servo_period": "servo_period_s", "limit_margin": "limit_margin_rad", "max_step": "max_step_rad",
        "gripper_assumed": "gripper_assumed_m"}

    bind_host: str = ""
    ports: dict[str, int] = Field(default_factory=lambda: {"left": 6511, "right": 6512})
    feedback_timeout_s: float = Field(0.05, gt=0.0)
    connect_timeout_s: float = Field(5.0, gt=0.0)
    servo_period_s: float = Field(0.004, gt=0.0)
    limit_margin_rad: float = Field(0.005, ge=0.0)
    max_step_rad: float = Field(0.02, gt=0.0)
    gripper_assumed_m: tuple[float, float] = (0.0, 0.0)
    rws_url: str | None = None
    rws_user: str = "Default User"
    rws_password: str = "robotics"


def _bound_egm(host: str, port: int):
    """An ``abb_robot_client.egm.EGM`` whose socket binds ``(host, port)`` (port 0 = any free)."""
    from abb_robot_client.egm import EGM

    egm = EGM.__new__(EGM)
    egm.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    egm.socket.bind((host, port))
    egm.send_sequence_number = 0
    egm.egm_addr = None
    egm.count = 0
    return egm


class EgmRobot(Robot):
    """Both YuMi arms over EGM.

    Args:
        config: ports, timeouts, limits.
        lower: (14,) joint lower limits [rad] (from the robot description).
        upper: (14,) joint upper limits [rad].
        clock: time source for stamps and link checks [s].
    """

    def __init__(self, config: EgmConfig | None = None, lower: np.ndarray | None = None,
                 upper: np.ndarray | None = None, clock=time.monotonic):
        self.config = config or EgmConfig()
        if set(self.config.ports) != set(ARMS):
            raise ControllerError(f"EGM ports must name both arms {ARMS}, got {sorted(self.config.ports)}")
        if lower is None or upper is None:
            from vitac.runtime.kinematics import YumiKinematics

            kin = YumiKinematics()
            lower, upper = kin.lower, kin.upper
        self.lower = np.asarray(lower, dtype=float) + self.config.limit_margin_rad
        self.upper = np.asarray(upper, dtype=float) - self.config.limit_margin_rad
        self.servo_period = self.config.servo_period_s
        self.clock = clock
        self._egm: dict[str, object] = {}
        self._q = {arm: None for arm in ARMS}
        self._q_prev = {arm: None for arm in ARMS}
        self._stamp = {arm: -np.inf for arm in ARMS}
        self._stamp_prev = {arm: -np.inf for arm in ARMS}
        self._ok = {arm: False for arm in ARMS}
        self._last_sent: np.ndarray | None = None
        self._gripper = np.asarray(self.config.gripper_assumed_m, dtype=float).copy()
        self._rws = None
        self._lock = threading.Lock()
        self.sent_count = 0

    # ------------------------------------------------------------------ link
    @property
    def ports(self) -> dict[str, int]:
        """arm -> the UDP port actually bound (useful with port 0)."""
        return {arm: egm.socket.getsockname()[1] for arm, egm in self._egm.items()}

    def bind(self) -> None:
        """Bind both UDP ports (no waiting); idempotent.

        Raises:
            LinkError: a port is in use or cannot be bound.
        """
        for arm in ARMS:
            if arm not in self._egm:
                try:
                    self._egm[arm] = _bound_egm(self.config.bind_host, int(self.config.ports[arm]))
                except OSError as exc:
                    self.close()
                    raise LinkError(f"EGM {arm} arm: cannot bind UDP {self.config.bind_host or '*'}:"
                                    f"{self.config.ports[arm]}: {exc}") from None

    def connect(self) -> None:
        """Bind and wait until both arms have sent feedback.

        Raises:
            LinkError: no feedback from an arm within ``connect_timeout_s``.
        """
        self.bind()
        deadline = time.monotonic() + self.config.connect_timeout_s
        while time.monotonic() < deadline:
            self._receive(timeout=0.01)
            if all(self._q[arm] is not None for arm in ARMS):
                if self.config.rws_url:
                    self._connect_rws()
                return
        missing = [arm for arm in ARMS if self._q[arm] is None]
        raise LinkError(f"no EGM feedback from the {', '.join(missing)} arm(s) within "
                        f"{self.config.connect_timeout_s} s on ports {self.ports} "
                        f"(is EGMRunJoint running and the UdpUc device pointing at this computer?)")

    def _connect_rws(self) -> None:
        from abb_robot_client.rws import RWS

        self._rws = RWS(self.config.rws_url, self.config.rws_user, self.config.rws_password)

    def _receive(self, timeout: float = 0.0) -> None:
        for arm, egm in self._egm.items():
            t = timeout
            while True:
                ok, state = egm.receive_from_robot(timeout=t)
                t = 0.0
                if not ok:
                    break
                if state.joint_angles is None:
                    continue
                try:
                    q = egm_to_joints(state.joint_angles, state.external_axes)
                except InputError:
                    self._ok[arm] = False
                    continue
                now = self.clock()
                with self._lock:
                    self._q_prev[arm], self._stamp_prev[arm] = self._q[arm], self._stamp[arm]
                    self._q[arm], self._stamp[arm] = q, now
                    self._ok[arm] = bool(state.motors_on and state.rapid_running)

    # ------------------------------------------------------------------ Robot
    def read_state(self) -> RobotState:
        """Drain the sockets and return the newest feedback of both arms.

        ``connected`` is False when an arm's feedback is older than ``feedback_timeout_s``,
        its motors are off or its RAPID program is not running. Velocities are the finite
        difference of the last two feedback packets (EGM feedback carries none).
        """
        self._receive(timeout=0.0)
        now = self.clock()
        with self._lock:
            q = np.zeros(14)
            dq = np.zeros(14)
            connected = True
            for i, arm in enumerate(ARMS):
                sl = slice(7 * i, 7 * i + 7)
                if self._q[arm] is None:
                    connected = False
                    continue
                q[sl] = self._q[arm]
                if self._q_prev[arm] is not None and self._stamp[arm] > self._stamp_prev[arm]:
                    dq[sl] = (self._q[arm] - self._q_prev[arm]) / (self._stamp[arm] - self._stamp_prev[arm])
                if now - self._stamp[arm] > self.config.feedback_timeout_s or not self._ok[arm]:
                    connected = False
        return RobotState(timestamp=now, joint_positions=q, joint_velocities=dq,
                          gripper=self._gripper.copy(), connected=connected)

    def command_joints(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> np.ndarray:
        """Send (14,) [rad] (and [rad/s] feed-forward) to both arms, limit-clipped, in degrees.

        Returns:
            The positions actually sent [rad].

        Raises:
            InputError: not a finite (14,) vector.
            LinkError: the arm has not sent feedback yet (EGM answers to the sender's address).
        """
        q = np.asarray(positions, dtype=float)
        if q.shape != (14,) or not np.all(np.isfinite(q)):
            raise InputError("positions", "finite (14,) [rad]", describe_array(q))
        q = np.clip(q, self.lower, self.upper)
        ref = self._last_sent
        if ref is None and all(self._q[arm] is not None for arm in ARMS):
            ref = np.concatenate([self._q[arm] for arm in ARMS])
        if ref is not None:
            q = ref + np.clip(q - ref, -self.config.max_step_rad, self.config.max_step_rad)
        dq = None
        if velocities is not None:
            dq = np.asarray(velocities, dtype=float)
            if dq.shape != (14,) or not np.all(np.isfinite(dq)):
                raise InputError("velocities", "finite (14,) [rad/s]", describe_array(dq))
        for i, arm in enumerate(ARMS):
            sl = slice(7 * i, 7 * i + 7)
            joints, external = joints_to_egm(q[sl])
            speed = ext_speed = None
            if dq is not None:
                speed, ext_speed = joints_to_egm(dq[sl])
            egm = self._egm.get(arm)
            if egm is None or not egm.send_to_robot(joints, speed_ref=speed, external_joints=external,
                                                    external_joints_speed=ext_speed):
                raise LinkError(f"EGM {arm} arm: cannot send (no feedback received yet, or socket closed)")
        self._last_sent = q.copy()
        self.sent_count += 1
        return q

    def command_grippers(self, openings: np.ndarray) -> np.ndarray:
        """Gripper openings (2,) [m] over RWS when configured; otherwise the grasp is held.

        Returns:
            What was commanded (the held opening when there is no RWS link).

        Raises:
            InputError: not a finite (2,) vector (nothing is sent).
            ControllerError: RWS refused or failed the write (HTTP 401, unknown RAPID symbol,
                no connection); ``abb_robot_client`` raises bare ``Exception`` for these.
        """
        g = np.asarray(openings, dtype=float)
        if g.shape != (2,) or not np.all(np.isfinite(g)):
            raise InputError("openings", "finite (2,) [m]", describe_array(g))
        if self._rws is None:
            return self._gripper.copy()
        g = np.clip(g, 0.0, 0.025)
        for i, task in enumerate(("T_ROB_L", "T_ROB_R")):
            try:
                self._rws.set_rapid_variable_num("gripper_target", float(g[i]) * 1e3, task)  # [mm] in RAPID
            except Exception as exc:  # the library's errors are not VitacErrors: the controller would not trip
                raise ControllerError(f"RWS gripper command: setting {task}/gripper_target at "
                                      f"{self.config.rws_url} failed: {exc}") from exc
        self._gripper = g.copy()
        return g

    def close(self) -> None:
        for egm in self._egm.values():
            egm.close()
        self._egm = {}
