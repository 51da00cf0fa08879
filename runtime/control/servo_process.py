"""The servo loop in its own process, parent side: :class:`ServoProcess` and :class:`ServoRobot`.

The child side is :mod:`vitac.runtime.control.servo_child`; the ring both share is
:mod:`vitac.runtime.control.servo_ring`.

Why a process (issue 6, ``docs/controller.md``): in one Python process the 250 Hz servo
thread shares the interpreter lock with HDF5 writes, JPEG encoding, contact extraction,
the simulator's renderer and onnxruntime's marshalling; measured on a 2-core machine it
then misses about 1 % of its 4 ms periods, with gaps up to ~100 ms. A child process with
its own interpreter, garbage collector off, pinned to the servo CPU and, where allowed,
under ``SCHED_FIFO``, only runs Ruckig and writes the command.

Protocol (one writer per channel, no locks on the hot path):

- parent → child: the child's stdin as a :class:`multiprocessing.connection.Connection`
  of small pickled tuples, lossless and in order (the child is ``python -m
  vitac.runtime.control.servo_child``, not a ``multiprocessing`` spawn, so it never
  re-imports the caller's ``__main__``):
  ``("reset", q, dq, serial)``, ``("target", q, dq_ff, arrival_s, serial)``,
  ``("stop", serial)``, ``("pause",)``, ``("resume",)``, ``("quit",)``. The child drains it
  at the start of every tick.
- child → parent: a ring of rows in :mod:`multiprocessing.shared_memory`, one row per servo
  tick (:mod:`~vitac.runtime.control.servo_ring`: command time, serial of the last message
  applied, q, dq, the robot's feedback) and a tick counter written after the row. The
  parent reads every row it has not seen (:meth:`ServoProcess.read_new`); with a ring of
  4096 rows (16 s) it can fall behind by seconds without losing one.

Who sends the commands:

- **the child** when it is given a robot (``robot={"kind": "egm", ...}``): it owns the EGM
  sockets (:class:`~vitac.runtime.robots.egm.EgmRobot`), sends every command itself and
  puts the feedback in the row; the parent sees the robot through :class:`ServoRobot`.
  While paused it keeps reading feedback (rows with ``commanded = 0``) and sends nothing,
  as the in-process backend does between runs. Gripper commands are not available this way
  (the RWS HTTP calls would block the servo loop): ``gripper_mode`` must be ``hold``.
- **the parent** otherwise (the simulator): the controller's plant thread forwards every
  row to the robot, so the simulated world steps once per row and follows the child's
  stream exactly.

Either way the deadline bookkeeping uses the child's timestamps.

Starts and errors: owning the robot, the child re-anchors the robot's command reference at
the newest measurement on every ``reset`` and ``resume`` (a run starts where the arm is);
when it cannot (no fresh feedback) it sends nothing and its rows say ``link_ok = 0``. The
reason for a link that went down, a robot call that raised, or the exception that ended
the child's loop (a Ruckig error) is written to the ring's failure slot;
:meth:`ServoProcess.failure` returns it, so the parent's fault carries the original message.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from vitac.runtime.control.servo_ring import (RING_ROWS, ServoRecord, failure_arrays, read_failure, read_row,
                                              ring_arrays, ring_bytes)
from vitac.runtime.control.streaming import StreamState, finite_vector
from vitac.runtime.errors import ControllerError
from vitac.runtime.robot import Robot, RobotState

__all__ = ["ServoProcess", "ServoRecord", "ServoRobot", "RING_ROWS"]

class ServoProcess(StreamState):
    """Parent side: a :class:`~vitac.runtime.control.streaming.JointStreamer` in a child process.

    Offers the streamer's interface (:meth:`reset`, :meth:`set_target`, :meth:`stop`,
    :attr:`position` — the newest row the parent has read —, :attr:`stopping`, :attr:`at_rest`) so the controller's policy step is
    the same code for both, plus :meth:`read_new` for the rows the child produced.

    Args:
        period: servo period [s].
        max_velocity, max_acceleration, max_jerk: (n,) limits [rad/s, rad/s^2, rad/s^3].
        lower, upper: (n,) joint limits [rad] (targets are clipped inside).
        hold_after_s: see :class:`~vitac.runtime.control.streaming.JointStreamer`.
        cpus: CPUs the child is pinned to (None = any).
        priority: ``SCHED_FIFO`` priority of the child (1-99; None = normal scheduling).
            Needs ``CAP_SYS_NICE`` (root, or ``AmbientCapabilities=CAP_SYS_NICE`` in the
            systemd unit); without it the child runs at normal priority and says so in
            :attr:`info`.
        robot: what the child commands itself: ``{"kind": "egm", "config": EgmConfig fields,
            "lower": (14,), "upper": (14,), "velocity_limit": (14,) [rad/s] (optional, default
            YuMi's)}``; None = the parent forwards the rows.
        start_timeout_s: how long to wait for the child to come up (and, with a robot, for
            both arms' first feedback) [s].
        tcp_guard: the child streamer's TCP speed guard
            (:func:`~vitac.runtime.control.stream_guard.tcp_guard_spec`; None = none).

    Raises:
        ControllerError: the child did not start, or its robot did not connect (the
            message is the robot's).
    """

    def __init__(self, period: float, max_velocity: np.ndarray, max_acceleration, max_jerk, lower: np.ndarray,
                 upper: np.ndarray, hold_after_s: float = 0.02, cpus: list[int] | None = None,
                 priority: int | None = 50, robot: dict[str, Any] | None = None,
                 start_timeout_s: float = 30.0, tcp_guard: dict[str, Any] | None = None):
        vmax = np.asarray(max_velocity, dtype=float)
        self.n = int(vmax.size)
        self.period = float(period)
        self.lower = np.array(np.broadcast_to(lower, (self.n,)), float)
        self.upper = np.array(np.broadcast_to(upper, (self.n,)), float)
        spec = {"n": self.n, "rows": RING_ROWS, "period": self.period, "max_velocity": vmax,
                "max_acceleration": np.broadcast_to(max_acceleration, (self.n,)).astype(float),
                "max_jerk": np.broadcast_to(max_jerk, (self.n,)).astype(float), "lower": self.lower,
                "upper": self.upper, "hold_after_s": float(hold_after_s), "cpus": cpus, "priority": priority,
                "robot": robot, "tcp_guard": tcp_guard}
        self.owns_robot = robot is not None
        self._shm = shared_memory.SharedMemory(create=True, size=ring_bytes(self.n))
        self._counter, self._ring = ring_arrays(self._shm.buf, self.n)
        self._counter[0] = 0
        self._ring[:] = 0.0  # allocate the shared pages before the child's loop first writes them
        self._failure_head, self._failure_text = failure_arrays(self._shm.buf, self.n)
        self._failure_head[:] = 0
        # a fresh interpreter, not a fork: forking a process that runs threads is unsafe
        self._proc = subprocess.Popen([sys.executable, "-m", "vitac.runtime.control.servo_child"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=True)
        self._conn = Connection(os.dup(self._proc.stdin.fileno()), readable=False)
        self._reply = Connection(os.dup(self._proc.stdout.fileno()), writable=False)
        self._proc.stdin.close()
        self._proc.stdout.close()
        self._conn.send((self._shm.name, spec))
        if not self._reply.poll(start_timeout_s):
            self.close()
            raise ControllerError(f"the servo process did not start within {start_timeout_s} s")
        try:
            tag, self.info = self._reply.recv()
        except EOFError:
            code = self._proc.wait(timeout=5.0)
            self.close()
            raise ControllerError(f"the servo process exited while starting (exit code {code})") from None
        if tag == "error":
            self.close()
            raise ControllerError(f"the servo process could not start: {self.info}")
        if self.owns_robot:  # the first feedback row, so ServoRobot.read_state is valid at once
            deadline = time.monotonic() + 2.0
            while int(self._counter[0]) == 0:
                if time.monotonic() > deadline or self._proc.poll() is not None:
                    self.close()
                    raise ControllerError("the servo process connected the robot but wrote no feedback row")
                time.sleep(0.001)
        self._serial = 0
        self._read = 0
        self._position = np.zeros(self.n)
        self._velocity = np.zeros(self.n)
        self._stopping = True
        self._at_rest = True
        self._position_serial = 0
        self.lost_rows = 0

    # ------------------------------------------------------------------ messages
    def _send(self, *msg) -> None:
        if self._proc.poll() is not None:
            why = self.failure()
            raise ControllerError(f"the servo process is gone (exit code {self._proc.returncode})"
                                  + (f": {why}" if why else ""))
        try:
            self._conn.send(msg)
        except (BrokenPipeError, OSError) as exc:
            raise ControllerError(f"cannot reach the servo process: {exc}") from exc

    def _vector(self, name: str, x) -> np.ndarray:
        return finite_vector(name, x, self.n)

    def resume(self) -> None:
        """Start ticking (a run begins)."""
        self._read = int(self._counter[0])
        self._send("resume")

    def pause(self) -> None:
        """Stop ticking (a run is over; the robot's own controller holds the arm)."""
        self._send("pause")

    def reset(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Restart the stream from ``position`` [rad], at rest unless ``velocity``."""
        p = self._vector("position", position)
        v = np.zeros(self.n) if velocity is None else self._vector("velocity", velocity)
        self._serial += 1
        self._send("reset", p, v, self._serial)
        self._position, self._velocity, self._position_serial = p.copy(), v.copy(), self._serial
        self._stopping, self._at_rest = True, not np.any(v)

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None,
                   arrival_s: float = 0.0) -> np.ndarray:
        """Stream toward ``position``; returns the clipped target (as the child will use it)."""
        p = np.clip(self._vector("position", position), self.lower, self.upper)
        v = np.zeros(self.n) if velocity is None else self._vector("velocity", velocity)
        self._serial += 1
        self._send("target", p, v, float(arrival_s), self._serial)
        self._stopping = False
        return p

    def stop(self) -> None:
        """Decelerate to rest in the child (the controlled stop)."""
        self._serial += 1
        self._send("stop", self._serial)
        self._stopping = True

    @property
    def serial(self) -> int:
        """Serial of the last message sent."""
        return self._serial

    # ------------------------------------------------------------------ rows
    def read_new(self) -> list[ServoRecord]:
        """Every row the child produced since the last call, oldest first."""
        end = int(self._counter[0])
        start = self._read
        if end - start > RING_ROWS:
            self.lost_rows += end - start - RING_ROWS
            start = end - RING_ROWS
        rows = [self._ring[i % RING_ROWS].copy() for i in range(start, end)]
        self._read = end
        out = [rec for rec in map(self._record, rows) if rec.commanded]
        for rec in out:
            if rec.serial >= self._position_serial:
                self._position, self._velocity = rec.position, rec.velocity
                self._position_serial = rec.serial
                if rec.serial == self._serial:
                    self._at_rest = rec.at_rest
                    self._stopping = rec.stopping
        return out

    def _record(self, r: np.ndarray) -> ServoRecord:
        return read_row(r, self.n)

    def latest(self) -> ServoRecord | None:
        """The newest row, whether or not :meth:`read_new` has consumed it (None before the first)."""
        end = int(self._counter[0])
        return None if end == 0 else self._record(self._ring[(end - 1) % RING_ROWS].copy())

    @property
    def at_rest(self) -> bool:
        """At rest as of the newest row that had applied the last message."""
        return self._at_rest and self._position_serial == self._serial

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def failure(self) -> str | None:
        """The child's last error message (why its link went down, a robot call that raised, the
        exception that ended its loop), None when it reported none. Readable after it died."""
        if getattr(self, "_failure_head", None) is None:
            return None
        return read_failure(self._failure_head, self._failure_text)

    def close(self) -> None:
        """Stop the child and free the shared memory; idempotent."""
        proc = getattr(self, "_proc", None)
        if proc is not None and proc.poll() is None:
            try:
                self._conn.send(("quit",))
            except (BrokenPipeError, OSError):
                pass
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=2.0)
        for name in ("_conn", "_reply"):
            c = getattr(self, name, None)
            if c is not None:
                c.close()
                setattr(self, name, None)
        shm = getattr(self, "_shm", None)
        if shm is not None:
            self._counter = self._ring = self._failure_head = self._failure_text = None
            try:
                shm.close()
                shm.unlink()
            except (FileNotFoundError, BufferError):
                pass
            self._shm = None

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass



class ServoRobot(Robot):
    """The robot as the parent sees it when the servo process owns the link.

    ``read_state`` is the newest feedback the child put in the ring; commands are the
    child's (``command_joints`` refuses, so nothing can bypass the stream). Grippers go
    over RWS from this process when ``grippers`` is given (outside a trace: traces hold
    the grasp with the servo process).

    Args:
        servo: a :class:`ServoProcess` started with a robot.
        gripper: openings (left, right) reported [m] (EGM has no gripper feedback).
        feedback_timeout_s: feedback older than this, or no row for this long, is a lost link [s].
        grippers: an :class:`~vitac.runtime.robots.rws_grippers.RwsGrippers` (None = no gripper control).
    """

    servo_period = 0.004

    def __init__(self, servo: ServoProcess, gripper=(0.0, 0.0), feedback_timeout_s: float = 0.05,
                 grippers=None):
        if not servo.owns_robot:
            raise ControllerError("ServoRobot needs a servo process that owns the robot link")
        self.servo, self.servo_period = servo, servo.period
        self.grippers = grippers
        self.gripper = np.asarray(gripper, dtype=float)
        self.feedback_timeout_s = float(feedback_timeout_s)

    def read_state(self) -> RobotState:
        rec = self.servo.latest()
        now = time.monotonic()
        if rec is None or not np.all(np.isfinite(rec.measured_position)):
            n = self.servo.n
            return RobotState(timestamp=now, joint_positions=np.zeros(n), joint_velocities=np.zeros(n),
                              gripper=self.gripper.copy(), connected=False)
        fresh = (now - rec.feedback_time_s <= self.feedback_timeout_s
                 and time.perf_counter() - rec.time_s <= self.feedback_timeout_s and self.servo.alive)
        return RobotState(timestamp=rec.feedback_time_s, joint_positions=rec.measured_position.copy(),
                          joint_velocities=rec.measured_velocity.copy(), gripper=self.gripper.copy(),
                          connected=bool(rec.link_ok and fresh))

    def command_joints(self, positions, velocities=None):
        raise ControllerError("the servo process commands this robot; stream through ServoProcess.set_target")

    def command_grippers(self, openings):
        if self.grippers is None:
            raise ControllerError("gripper commands are not available with the servo process without RWS "
                                  "(set robot.rws_url)")
        self.gripper = self.grippers.command(openings)
        return self.gripper.copy()

    def reanchor(self) -> None:
        """Check there is fresh feedback to start from; the child re-anchors on the run's reset/resume.

        Raises:
            ControllerError: the newest feedback is stale or the link is down (with the child's reason).
        """
        state = self.read_state()
        if not state.connected:
            why = self.servo.failure() if self.servo.alive else "the servo process is gone"
            raise ControllerError("cannot start from the measured state: no fresh robot feedback in the servo "
                                  "process" + (f" ({why})" if why else ""))

    def connect(self) -> None:
        """The child connected before it reported ready."""

    def close(self) -> None:
        if self.grippers is not None:
            self.grippers.close()
        self.servo.close()
