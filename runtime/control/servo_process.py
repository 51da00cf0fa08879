"""The servo loop in its own process: Ruckig streaming at 250 Hz, free of the controller's GIL.

Why a process (issue 6, ``docs/controller.md``): in one Python process the 250 Hz servo
thread shares the interpreter lock with HDF5 writes, JPEG encoding, contact extraction,
the simulator's renderer and onnxruntime's marshalling; measured on a 2-core machine it
then misses about 1 % of its 4 ms periods, with gaps up to ~100 ms. A child process with
its own interpreter, garbage collector off, pinned to the servo CPU and, where allowed,
under ``SCHED_FIFO``, only runs Ruckig and writes the command.

Protocol (one writer per channel, no locks on the hot path):

- parent → child: the child's stdin as a :class:`multiprocessing.connection.Connection`
  of small pickled tuples, lossless and in order (the child is ``python -m
  vitac.runtime.control.servo_process``, not a ``multiprocessing`` spawn, so it never
  re-imports the caller's ``__main__``):
  ``("reset", q, dq, serial)``, ``("target", q, dq_ff, arrival_s, serial)``,
  ``("stop", serial)``, ``("pause",)``, ``("resume",)``, ``("quit",)``. The child drains it
  at the start of every tick.
- child → parent: a ring of :data:`RECORD` rows in :mod:`multiprocessing.shared_memory`,
  one row per servo tick — ``[t, serial, stopping, at_rest, commanded, link_ok,
  feedback_time, q (n), dq (n), q_measured (n), dq_measured (n)]`` with ``t`` the
  ``time.perf_counter`` time the command was produced (``CLOCK_MONOTONIC``, the same clock
  in both processes on Linux) and ``serial`` the last parent message applied — and a tick
  counter written after the row. The parent reads every row it has not seen
  (:meth:`ServoProcess.read_new`); with a ring of 4096 rows (16 s) it can fall behind by
  seconds without losing one.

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
"""
from __future__ import annotations

import dataclasses
import gc
import os
import subprocess
import sys
import time
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from vitac.runtime.control.streaming import StreamState, finite_vector
from vitac.runtime.errors import ControllerError
from vitac.runtime.robot import Robot, RobotState

__all__ = ["ServoProcess", "ServoRecord", "ServoRobot", "RING_ROWS"]

#: rows in the shared ring (16 s at 250 Hz)
RING_ROWS = 4096
#: columns before the joint vectors: time, serial, stopping, at_rest, commanded, link_ok, feedback time
_HEAD = 7


@dataclasses.dataclass(frozen=True)
class ServoRecord:
    """One servo tick as the child produced it.

    Attributes:
        time: ``perf_counter`` time the command was produced [s].
        serial: serial of the last parent message the child had applied.
        stopping: the stream was decelerating to rest.
        at_rest: streamed velocity and acceleration were zero.
        position: (n,) command [rad].
        velocity: (n,) command [rad/s].
        commanded: the child sent (or produced) a command in this row (False while paused).
        link_ok: the child's robot link was up (always True without a robot).
        feedback_time: ``time.monotonic`` of the newest robot feedback [s] (NaN without a robot).
        measured_position: (n,) robot feedback [rad] (NaN without a robot).
        measured_velocity: (n,) [rad/s] (NaN without a robot).
    """

    time: float
    serial: int
    stopping: bool
    at_rest: bool
    position: np.ndarray
    velocity: np.ndarray
    commanded: bool = True
    link_ok: bool = True
    feedback_time: float = float("nan")
    measured_position: np.ndarray | None = None
    measured_velocity: np.ndarray | None = None


def _child_robot(spec: dict[str, Any] | None):
    """The robot the child commands itself, connected (None: the parent forwards the rows)."""
    if not spec:
        return None
    if spec.get("kind") != "egm":
        raise ControllerError(f"servo process: unknown robot kind {spec.get('kind')!r} (expected 'egm')")
    from vitac.runtime.robots.egm import EgmConfig, EgmRobot

    robot = EgmRobot(EgmConfig(**spec["config"]), np.asarray(spec["lower"]), np.asarray(spec["upper"]))
    robot.connect()
    return robot


def _lock_memory() -> bool:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault (and no reclaim behind one) in the loop."""
    try:
        import ctypes
        import ctypes.util

        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.mlockall(1 | 2) == 0
    except (OSError, AttributeError):
        return False


def _servo_main(conn: Connection, reply: Connection, shm_name: str, spec: dict[str, Any]) -> None:
    """The child: drain messages, one Ruckig update, one ring row, sleep to the next deadline."""
    gc.disable()
    info: dict[str, Any] = {"pid": os.getpid(), "pinned": False, "sched_fifo": False, "memory_locked": False}
    if spec.get("cpus") and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, set(spec["cpus"]))
            info["pinned"] = True
        except OSError:
            pass
    if spec.get("priority") and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(spec["priority"])))
            info["sched_fifo"] = True
        except (OSError, PermissionError):
            pass  # no CAP_SYS_NICE: normal priority (reported to the parent)
    from vitac.runtime.control.streaming import JointStreamer

    n, rows = int(spec["n"]), int(spec["rows"])
    try:
        robot = _child_robot(spec.get("robot"))
    except Exception as exc:
        reply.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    shm = shared_memory.SharedMemory(name=shm_name)
    try:  # the parent owns the segment: keep this process's resource tracker from unlinking it
        from multiprocessing import resource_tracker
        resource_tracker.unregister(shm._name, "shared_memory")
    except Exception:
        pass
    try:
        counter = np.ndarray((1,), dtype=np.int64, buffer=shm.buf, offset=0)
        ring = np.ndarray((rows, _HEAD + 4 * n), dtype=np.float64, buffer=shm.buf, offset=8)
        streamer = JointStreamer(spec["period"], spec["max_velocity"], spec["max_acceleration"],
                                 spec["max_jerk"], spec["lower"], spec["upper"], spec["hold_after_s"])
        ring[:] = 0.0                      # touch every page of the ring now, not in the loop
        info["memory_locked"] = _lock_memory()
        period, serial, active, index = float(spec["period"]), 0, False, 0
        nan = np.full(n, np.nan)
        reply.send(("ready", info))
        next_tick = time.perf_counter()
        while True:
            if not active and robot is None:
                if not conn.poll(0.05):
                    if os.getppid() == 1:
                        return  # the parent died
                    continue
            while conn.poll():
                msg = conn.recv()
                kind = msg[0]
                if kind == "quit":
                    return
                if kind == "pause":
                    active = False
                elif kind == "resume":
                    active, next_tick = True, time.perf_counter()
                elif kind == "reset":
                    streamer.reset(msg[1], msg[2])
                    serial = msg[3]
                elif kind == "target":
                    streamer.set_target(msg[1], msg[2], arrival_s=msg[3])
                    serial = msg[4]
                elif kind == "stop":
                    streamer.stop()
                    serial = msg[1]
            link_ok, fb_time, q_meas, dq_meas = True, np.nan, nan, nan
            if robot is not None:
                state = robot.read_state()
                link_ok, fb_time = bool(state.connected), float(state.timestamp)
                q_meas, dq_meas = state.joint_positions, state.joint_velocities
            if active:
                sample = streamer.update()
                q_cmd, dq_cmd = sample.position, sample.velocity
                if robot is not None:
                    try:
                        robot.command_joints(q_cmd, dq_cmd)
                    except Exception:
                        link_ok = False  # the parent faults on the row; the robot's own timeout stops it
            else:
                q_cmd, dq_cmd = streamer.position, np.zeros(n)
            now = time.perf_counter()
            row = ring[index % rows]
            row[:_HEAD] = (now, serial, streamer.stopping, streamer.at_rest, active, link_ok, fb_time)
            row[_HEAD:_HEAD + n] = q_cmd
            row[_HEAD + n:_HEAD + 2 * n] = dq_cmd
            row[_HEAD + 2 * n:_HEAD + 3 * n] = q_meas
            row[_HEAD + 3 * n:] = dq_meas
            index += 1
            counter[0] = index  # written after the row: a reader never sees a half-written row
            next_tick += period
            delay = next_tick - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:
                next_tick = time.perf_counter()  # fell behind: re-anchor (the parent counts the gap)
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return
    finally:
        shm.close()
        if robot is not None:
            robot.close()


def main() -> int:
    """Child entry point: the spec arrives as the first message on stdin."""
    conn, reply = Connection(os.dup(0), writable=False), Connection(os.dup(1), readable=False)
    sys.stdout = sys.stderr  # fd 1 carries the reply channel; nothing else may print there
    try:
        shm_name, spec = conn.recv()
    except EOFError:
        return 1
    _servo_main(conn, reply, shm_name, spec)
    return 0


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
            "lower": (14,), "upper": (14,)}``; None = the parent forwards the rows.
        start_timeout_s: how long to wait for the child to come up (and, with a robot, for
            both arms' first feedback) [s].

    Raises:
        ControllerError: the child did not start, or its robot did not connect (the
            message is the robot's).
    """

    def __init__(self, period: float, max_velocity: np.ndarray, max_acceleration, max_jerk, lower: np.ndarray,
                 upper: np.ndarray, hold_after_s: float = 0.02, cpus: list[int] | None = None,
                 priority: int | None = 50, robot: dict[str, Any] | None = None,
                 start_timeout_s: float = 30.0):
        vmax = np.asarray(max_velocity, dtype=float)
        self.n = int(vmax.size)
        self.period = float(period)
        self.lower = np.array(np.broadcast_to(lower, (self.n,)), float)
        self.upper = np.array(np.broadcast_to(upper, (self.n,)), float)
        spec = {"n": self.n, "rows": RING_ROWS, "period": self.period, "max_velocity": vmax,
                "max_acceleration": np.broadcast_to(max_acceleration, (self.n,)).astype(float),
                "max_jerk": np.broadcast_to(max_jerk, (self.n,)).astype(float), "lower": self.lower,
                "upper": self.upper, "hold_after_s": float(hold_after_s), "cpus": cpus, "priority": priority,
                "robot": robot}
        self.owns_robot = robot is not None
        width = _HEAD + 4 * self.n
        self._shm = shared_memory.SharedMemory(create=True, size=8 + RING_ROWS * width * 8)
        self._counter = np.ndarray((1,), dtype=np.int64, buffer=self._shm.buf, offset=0)
        self._counter[0] = 0
        self._ring = np.ndarray((RING_ROWS, width), dtype=np.float64, buffer=self._shm.buf, offset=8)
        self._ring[:] = 0.0  # allocate the shared pages before the child's loop first writes them
        # a fresh interpreter, not a fork: forking a process that runs threads is unsafe
        self._proc = subprocess.Popen([sys.executable, "-m", "vitac.runtime.control.servo_process"],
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
            raise ControllerError(f"the servo process is gone (exit code {self._proc.returncode})")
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
        n = self.n
        return ServoRecord(float(r[0]), int(r[1]), bool(r[2]), bool(r[3]), r[_HEAD:_HEAD + n],
                           r[_HEAD + n:_HEAD + 2 * n], bool(r[4]), bool(r[5]), float(r[6]),
                           r[_HEAD + 2 * n:_HEAD + 3 * n], r[_HEAD + 3 * n:])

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
            self._counter = self._ring = None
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
    child's (``command_joints`` refuses, so nothing can bypass the stream).

    Args:
        servo: a :class:`ServoProcess` started with a robot.
        gripper: openings (left, right) reported [m] (EGM has no gripper feedback).
        feedback_timeout_s: feedback older than this, or no row for this long, is a lost link [s].
    """

    servo_period = 0.004

    def __init__(self, servo: ServoProcess, gripper=(0.0, 0.0), feedback_timeout_s: float = 0.05):
        if not servo.owns_robot:
            raise ControllerError("ServoRobot needs a servo process that owns the robot link")
        self.servo, self.servo_period = servo, servo.period
        self.gripper = np.asarray(gripper, dtype=float)
        self.feedback_timeout_s = float(feedback_timeout_s)

    def read_state(self) -> RobotState:
        rec = self.servo.latest()
        now = time.monotonic()
        if rec is None or not np.all(np.isfinite(rec.measured_position)):
            n = self.servo.n
            return RobotState(timestamp=now, joint_positions=np.zeros(n), joint_velocities=np.zeros(n),
                              gripper=self.gripper.copy(), connected=False)
        fresh = (now - rec.feedback_time <= self.feedback_timeout_s
                 and time.perf_counter() - rec.time <= self.feedback_timeout_s and self.servo.alive)
        return RobotState(timestamp=rec.feedback_time, joint_positions=rec.measured_position.copy(),
                          joint_velocities=rec.measured_velocity.copy(), gripper=self.gripper.copy(),
                          connected=bool(rec.link_ok and fresh))

    def command_joints(self, positions, velocities=None):
        raise ControllerError("the servo process commands this robot; stream through ServoProcess.set_target")

    def command_grippers(self, openings):
        raise ControllerError("gripper commands are not available with the servo process (gripper_mode must be "
                              "'hold')")

    def connect(self) -> None:
        """The child connected before it reported ready."""

    def close(self) -> None:
        self.servo.close()


if __name__ == "__main__":
    sys.exit(main())
