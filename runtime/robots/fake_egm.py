"""A fake ABB controller speaking EGM's real protobuf messages on loopback UDP (a test peer).

For each YuMi arm it sends ``EgmRobot`` feedback every sample period (4 ms) from a
127.0.0.1 socket to the client's port: ABB axes 1-6 in ``feedBack.joints`` and physical
axis 7 in ``feedBack.externalJoints`` [deg], ``planned`` = the last command, motor and RAPID
state, header sequence number and time. It parses the ``EgmSensor`` corrections it gets
back and moves its simulated arm toward the commanded joints, limited to a joint speed
(a first-order stand-in for the robot's servo), so a client sees its own commands in the
feedback as it would on a robot. Faults to inject: stop sending (link loss), motors off.

It binds loopback only: it is for tests and the bench, never a robot network.
"""
from __future__ import annotations

import collections
import socket
import threading
import time

import numpy as np

from vitac.runtime.pacer import Pacer
from vitac.runtime.spaces import ARMS

__all__ = ["FakeEgmController"]


class FakeEgmController:
    """Two fake EGM motion tasks (left and right arm).

    Args:
        client_ports: arm -> the UDP port the client (``EgmRobot``) listens on.
        q0: (14,) start joints [rad] in ARM_JOINT_NAMES order.
        period: feedback period [s].
        max_speed: joint speed of the simulated servo [rad/s].
    """

    def __init__(self, client_ports: dict[str, int], q0: np.ndarray, period: float = 0.004, max_speed: float = 3.0):
        from abb_robot_client._egm_protobuf import egm_pb2

        self._pb = egm_pb2
        self.client_ports = dict(client_ports)
        self.q = np.asarray(q0, dtype=float).copy()
        self.target = self.q.copy()
        self.period, self.max_speed = float(period), float(max_speed)
        self.sockets = {}
        for arm in ARMS:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            self.sockets[arm] = s
        self.sending = True
        self.motors_on = True
        self.received = {arm: 0 for arm in ARMS}
        self.last_sensor = {arm: None for arm in ARMS}
        self.last_speed_ref = {arm: None for arm in ARMS}
        #: arm -> every commanded (7,) joint vector [rad] received, oldest first (bounded)
        self.commands = {arm: collections.deque(maxlen=20000) for arm in ARMS}
        self._seq = 0
        self._lock = threading.Lock()
        self._running = False
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()

    # -------------------------------------------------------------- messages
    def _robot_message(self, arm: str):
        pb = self._pb
        i = ARMS.index(arm)
        q_deg = np.rad2deg(self.q[7 * i:7 * i + 7])
        t_deg = np.rad2deg(self.target[7 * i:7 * i + 7])
        msg = pb.EgmRobot()
        self._seq += 1
        msg.header.seqno = self._seq
        msg.header.tm = int((time.monotonic() - self._t0) * 1e3) & 0xFFFFFFFF
        msg.header.mtype = pb.EgmHeader.MessageType.Value("MSGTYPE_DATA")
        msg.feedBack.joints.joints.extend([float(q_deg[j]) for j in (0, 1, 3, 4, 5, 6)])
        msg.feedBack.externalJoints.joints.extend([float(q_deg[2])])
        msg.planned.joints.joints.extend([float(t_deg[j]) for j in (0, 1, 3, 4, 5, 6)])
        msg.planned.externalJoints.joints.extend([float(t_deg[2])])
        msg.motorState.state = pb.EgmMotorState.MotorStateType.Value("MOTORS_ON" if self.motors_on else "MOTORS_OFF")
        msg.rapidExecState.state = pb.EgmRapidCtrlExecState.RapidCtrlExecStateType.Value("RAPID_RUNNING")
        return msg

    def _take_sensor(self, arm: str, buf: bytes) -> None:
        pb = self._pb
        msg = pb.EgmSensor()
        msg.ParseFromString(buf)
        joints = list(msg.planned.joints.joints)
        ext = list(msg.planned.externalJoints.joints)
        if len(joints) < 6 or len(ext) < 1:
            return
        i = ARMS.index(arm)
        q = np.empty(7)
        q[[0, 1, 3, 4, 5, 6]] = joints[:6]
        q[2] = ext[0]
        with self._lock:
            self.target[7 * i:7 * i + 7] = np.deg2rad(q)
            self.received[arm] += 1
            self.commands[arm].append(np.deg2rad(q))
            self.last_sensor[arm] = msg
            if len(msg.speedRef.joints.joints) >= 6:
                self.last_speed_ref[arm] = list(msg.speedRef.joints.joints) + list(msg.speedRef.externalJoints.joints)

    # -------------------------------------------------------------- loop
    def step(self) -> None:
        """One sample period: read corrections, move the arms, send feedback."""
        for arm, s in self.sockets.items():
            while True:
                try:
                    buf, _ = s.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                self._take_sensor(arm, buf)
        with self._lock:
            if self.motors_on:
                step = np.clip(self.target - self.q, -self.max_speed * self.period, self.max_speed * self.period)
                self.q = self.q + step
            if self.sending:
                for arm, s in self.sockets.items():
                    try:
                        s.sendto(self._robot_message(arm).SerializeToString(), ("127.0.0.1", self.client_ports[arm]))
                    except OSError:
                        pass

    def _loop(self) -> None:
        pacer = Pacer(self.period, max_lag_s=0.0, clock=time.monotonic)  # late: re-anchor, never a burst
        while self._running:
            self.step()
            pacer.wait()

    def start(self) -> "FakeEgmController":
        """Start sending feedback at the sample rate from a thread."""
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="fake-egm", daemon=True)
        self._thread.start()
        return self

    def joints(self) -> np.ndarray:
        """The simulated arm joints (14,) [rad]."""
        with self._lock:
            return self.q.copy()

    def move_by_hand(self, q: np.ndarray) -> None:
        """Put the arms at ``q`` (14,) [rad] and hold them there (lead-through between runs)."""
        with self._lock:
            self.q = np.asarray(q, dtype=float).reshape(14).copy()
            self.target = self.q.copy()

    def sent_commands(self, start: int = 0) -> np.ndarray:
        """(m, 14) [rad]: the commands both arms received from index ``start`` on (paired in order)."""
        with self._lock:
            left, right = list(self.commands["left"])[start:], list(self.commands["right"])[start:]
        m = min(len(left), len(right))
        return np.array([np.r_[left[i], right[i]] for i in range(m)]).reshape(m, 14)

    def stop(self) -> None:
        """Stop the thread and close the sockets; idempotent."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for s in self.sockets.values():
            s.close()
        self.sockets = {}

    def __enter__(self) -> "FakeEgmController":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
