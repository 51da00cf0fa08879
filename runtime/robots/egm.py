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
every command into the joint limits (minus a margin) and, per joint, to the step the joint
can make in one servo period at its rated speed (the robot description's velocity limit x
``servo_period_s`` x ``max_step_velocity_scale``) from the command before it. That reference
is the newest *measurement* at the start of every run (:meth:`EgmRobot.reanchor`) and
whenever the last command is older than ``feedback_timeout_s``, never a command of an
earlier run: the arm may have been moved in between. Link loss (no feedback for
``feedback_timeout_s``, motors off or RAPID stopped) shows as ``RobotState.connected =
False`` with ``reason`` naming the arm and the cause; the controller faults on it.
Grippers: over RWS when ``rws_url`` is set (the YuMi SmartGripper's RAPID module must
expose ``gripper_target`` persistent variables per task, see docs/controller.md);
otherwise the grasp is held and :meth:`command_grippers` reports the last known opening.
Every RWS request times out after ``rws_timeout_s``.

Threads: :meth:`EgmRobot.read_state` may be called from several threads (the step and the
servo thread); one lock serialises draining the sockets, another guards the feedback and
the command reference.
"""
from __future__ import annotations

import socket
import threading
import time

import numpy as np

from vitac.runtime.errors import ControllerError, InputError, describe_array
from vitac.runtime.robot import Robot, RobotState
from vitac.runtime.robots.egm_config import EgmConfig
from vitac.runtime.robots.egm_joints import EGM_JOINT_ORDER, egm_to_joints, joints_to_egm
from vitac.runtime.robots.rws_grippers import RwsGrippers
from vitac.runtime.spaces import ARMS

__all__ = ["EgmConfig", "EgmRobot", "LinkError", "egm_to_joints", "joints_to_egm", "EGM_JOINT_ORDER"]


class LinkError(ControllerError):
    """The EGM link to the robot controller is down or never came up."""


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
        velocity_limit: (14,) joint speed limits [rad/s] (the description's; None = YuMi's).
        clock: time source for stamps and link checks [s].
    """

    def __init__(self, config: EgmConfig | None = None, lower: np.ndarray | None = None,
                 upper: np.ndarray | None = None, clock=time.monotonic, velocity_limit: np.ndarray | None = None):
        self.config = config or EgmConfig()
        if set(self.config.ports) != set(ARMS):
            raise ControllerError(f"EGM ports must name both arms {ARMS}, got {sorted(self.config.ports)}")
        if lower is None or upper is None or velocity_limit is None:
            from vitac.runtime.kinematics import YumiKinematics

            kin = YumiKinematics()
            lower = kin.lower if lower is None else lower
            upper = kin.upper if upper is None else upper
            velocity_limit = kin.velocity_limit if velocity_limit is None else velocity_limit
        vlim = np.asarray(velocity_limit, dtype=float).reshape(-1)
        if vlim.shape != (14,) or not np.all(np.isfinite(vlim)) or np.any(vlim <= 0):
            raise InputError("velocity_limit", "positive finite (14,) [rad/s]", describe_array(vlim))
        #: (14,) the largest change one command may make per joint [rad]
        self.max_step = vlim * self.config.servo_period_s * self.config.max_step_velocity_scale
        if self.config.max_step_rad is not None:
            self.max_step = np.minimum(self.max_step, self.config.max_step_rad)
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
        self._last_sent_time = -np.inf
        self._gripper = np.asarray(self.config.gripper_assumed_m, dtype=float).copy()
        self._rws = None
        self._lock = threading.Lock()      # feedback and command reference
        self._rx_lock = threading.Lock()   # one thread drains the sockets at a time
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
        c = self.config
        self._rws = RwsGrippers(c.rws_url, c.rws_user, c.rws_password, c.rws_timeout_s)
        self._rws.connect()

    def _receive(self, timeout: float = 0.0) -> None:
        with self._rx_lock:  # two drainers would interleave packets (an older one stored last)
            self._receive_locked(timeout)

    def _receive_locked(self, timeout: float) -> None:
        for arm, egm in list(self._egm.items()):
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
        its motors are off or its RAPID program is not running (``reason`` says which).
        Velocities are the finite difference of the last two feedback packets (EGM feedback
        carries none). Thread-safe.
        """
        self._receive(timeout=0.0)
        now = self.clock()
        with self._lock:
            q = np.zeros(14)
            dq = np.zeros(14)
            problems = []
            for i, arm in enumerate(ARMS):
                sl = slice(7 * i, 7 * i + 7)
                problem = self._link_problem(arm, now)
                if problem:
                    problems.append(problem)
                if self._q[arm] is None:
                    continue
                q[sl] = self._q[arm]
                if self._q_prev[arm] is not None and self._stamp[arm] > self._stamp_prev[arm]:
                    dq[sl] = (self._q[arm] - self._q_prev[arm]) / (self._stamp[arm] - self._stamp_prev[arm])
            gripper = self._gripper.copy()
        return RobotState(timestamp=now, joint_positions=q, joint_velocities=dq, gripper=gripper,
                          connected=not problems, reason="; ".join(problems))

    def _link_problem(self, arm: str, now: float) -> str:
        """Why ``arm``'s feedback is not usable now ("" when it is); call with ``_lock`` held."""
        if self._q[arm] is None:
            return f"EGM {arm} arm: no feedback received"
        if now - self._stamp[arm] > self.config.feedback_timeout_s:  # no age in the text: it stays one message
            return f"EGM {arm} arm: no feedback within feedback_timeout_s ({self.config.feedback_timeout_s} s)"
        if not self._ok[arm]:
            return f"EGM {arm} arm: motors off or RAPID not running"
        return ""

    def reanchor(self) -> np.ndarray:
        """Make the next command start from the newest measurement (a run begins here).

        The previous command is forgotten: the step clip of the next :meth:`command_joints`
        counts from the newest measurement at that moment (where the arm *is*), not from the
        last command of an earlier run (the arm may have been moved since).

        Returns:
            The measured (14,) joints [rad] now (fresh, checked).

        Raises:
            LinkError: no fresh, usable feedback from an arm (names the arm and why).
        """
        self._receive(timeout=0.0)
        now = self.clock()
        with self._lock:
            problems = [p for p in (self._link_problem(arm, now) for arm in ARMS) if p]
            if problems:
                raise LinkError("cannot start from the measured state: " + "; ".join(problems))
            self._last_sent = None  # the next command counts from the measurement newest *then*
            return np.concatenate([self._q[arm] for arm in ARMS])

    def command_joints(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> np.ndarray:
        """Send (14,) [rad] (and [rad/s] feed-forward) to both arms, limit-clipped, in degrees.

        Each joint moves at most :attr:`max_step` from the reference: the last command, or
        the newest measurement when there is none, it is older than ``feedback_timeout_s``,
        or :meth:`reanchor` was called since.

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
        now = self.clock()
        with self._lock:
            ref = self._last_sent
            if ref is None or now - self._last_sent_time > self.config.feedback_timeout_s:
                ref = None
                if all(self._q[arm] is not None for arm in ARMS):
                    ref = np.concatenate([self._q[arm] for arm in ARMS])
        if ref is not None:
            q = ref + np.clip(q - ref, -self.max_step, self.max_step)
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
        with self._lock:
            self._last_sent, self._last_sent_time = q.copy(), now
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
        g = self._rws.command(g)
        self._gripper = g.copy()
        return g

    def close(self) -> None:
        with self._rx_lock:
            for egm in self._egm.values():
                egm.close()
            self._egm = {}
        if self._rws is not None:
            self._rws.close()
            self._rws = None
