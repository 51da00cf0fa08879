"""The servo process's child: Ruckig streaming at 250 Hz in its own interpreter (``python -m`` this module).

Started by :class:`~vitac.runtime.control.servo_process.ServoProcess` (the parent side;
why a process, and the protocol, are in its module docstring). The child:

1. reads its spec (limits, CPUs, priority, robot) as the first message on stdin;
2. pins itself to ``cpus``, asks for ``SCHED_FIFO`` at ``priority`` (needs
   ``CAP_SYS_NICE``; refused = normal priority, reported), turns the garbage collector
   off, connects its robot when it owns one (EGM), touches every page of the ring and
   calls ``mlockall`` (no page fault in the loop), then answers ``("ready", info)`` or
   ``("error", message)`` on stdout;
3. loops on :class:`~vitac.runtime.pacer.Pacer` deadlines: drain the parent's
   messages, read the robot's feedback, one Ruckig update, send the command (when it owns
   the robot), one ring row (:mod:`~vitac.runtime.control.servo_ring`).

When it owns the robot, every ``reset`` and ``resume`` re-anchors the robot's command
reference at the newest measurement (:meth:`~vitac.runtime.robots.egm.EgmRobot.reanchor`),
so a run starts from where the arm is, not where the last run left it. Errors keep their
message: why the link is down (the robot's ``RobotState.reason``), a robot call that
raised, or the exception that ended the loop (a Ruckig error) go to the ring's failure
slot before the row that shows them, and :meth:`ServoProcess.failure` reads it.

It exits on ``quit``, when the pipe closes, or when its parent has died. This module is
not imported by :mod:`vitac.runtime.control`, so ``python -m`` runs it fresh.
"""
from __future__ import annotations

import gc
import os
import sys
import time
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from vitac.runtime.pacer import Pacer
from vitac.runtime.control.servo_ring import failure_arrays, ring_arrays, write_failure, write_row
from vitac.runtime.errors import ControllerError

__all__ = ["main"]


def _child_robot(spec: dict[str, Any] | None):
    """The robot the child commands itself, connected (None: the parent forwards the rows)."""
    if not spec:
        return None
    if spec.get("kind") != "egm":
        raise ControllerError(f"servo process: unknown robot kind {spec.get('kind')!r} (expected 'egm')")
    from vitac.runtime.robots.egm import EgmConfig, EgmRobot

    vlim = spec.get("velocity_limit")
    robot = EgmRobot(EgmConfig(**spec["config"]), np.asarray(spec["lower"]), np.asarray(spec["upper"]),
                     velocity_limit=None if vlim is None else np.asarray(vlim))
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


def _described(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _servo_main(conn: Connection, reply: Connection, shm_name: str, spec: dict[str, Any]) -> int:
    """The child: drain messages, one Ruckig update, one ring row, sleep to the next deadline.

    Returns:
        The exit status: 0 on ``quit`` or a closed pipe, 1 when an error ended the loop.
    """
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
        reply.send(("error", _described(exc)))
        return 1
    shm = shared_memory.SharedMemory(name=shm_name)
    try:  # the parent owns the segment: keep this process's resource tracker from unlinking it
        from multiprocessing import resource_tracker
        resource_tracker.unregister(shm._name, "shared_memory")
    except Exception:
        pass
    fail_head, fail_text = failure_arrays(shm.buf, n, rows)
    reported = [""]

    def report(message: str) -> None:  # once per distinct message: the slot is written rarely
        if message and message != reported[0]:
            write_failure(fail_head, fail_text, message)
            reported[0] = message

    def anchor() -> str:
        """Re-anchor the robot's command reference at its measurement; the error, or ""."""
        try:
            robot.reanchor()
            return ""
        except Exception as exc:
            return _described(exc)

    try:
        counter, ring = ring_arrays(shm.buf, n, rows)
        streamer = JointStreamer(spec["period"], spec["max_velocity"], spec["max_acceleration"],
                                 spec["max_jerk"], spec["lower"], spec["upper"], spec["hold_after_s"],
                                 tcp_guard=spec.get("tcp_guard"))
        ring[:] = 0.0                      # touch every page of the ring now, not in the loop
        info["memory_locked"] = _lock_memory()
        serial, active, index = 0, False, 0
        blocked = ""  # why the child may not command (a failed re-anchor); cleared by the next good one
        nan = np.full(n, np.nan)
        reply.send(("ready", info))
        pacer = Pacer(float(spec["period"]))
        while True:
            if not active and robot is None:
                if not conn.poll(0.05):
                    if os.getppid() == 1:
                        return 0  # the parent died
                    continue
            while conn.poll():
                msg = conn.recv()
                kind = msg[0]
                if kind == "quit":
                    return 0
                if kind == "pause":
                    active = False
                elif kind == "resume":
                    active = True
                    if robot is not None:
                        blocked = anchor()
                    pacer.start()
                elif kind == "reset":
                    streamer.reset(msg[1], msg[2])
                    serial = msg[3]
                    if robot is not None:
                        blocked = anchor()
                elif kind == "target":
                    streamer.set_target(msg[1], msg[2], arrival_s=msg[3])
                    serial = msg[4]
                elif kind == "stop":
                    streamer.stop()
                    serial = msg[1]
            link_ok, fb_time, q_meas, dq_meas = True, np.nan, nan, nan
            problem = ""  # the tick's first problem, reported before its row (one message per cause)
            if robot is not None:
                try:
                    state = robot.read_state()
                    link_ok, fb_time = bool(state.connected), float(state.timestamp)
                    q_meas, dq_meas = state.joint_positions, state.joint_velocities
                    if not link_ok:
                        problem = state.reason or "robot feedback lost"
                except Exception as exc:
                    link_ok = False
                    problem = f"reading the robot: {_described(exc)}"
            if active:
                sample = streamer.update()
                q_cmd, dq_cmd = sample.position, sample.velocity
                if robot is not None:
                    if blocked:
                        link_ok = False  # nothing is sent from a stale reference
                        problem = problem or blocked
                    else:
                        try:  # the row carries what was sent, after the robot's own clipping
                            q_cmd = robot.command_joints(q_cmd, dq_cmd)
                        except Exception as exc:
                            link_ok = False  # the parent faults on the row; the robot's own timeout stops it
                            problem = problem or f"commanding the robot: {_described(exc)}"
            else:
                q_cmd, dq_cmd = streamer.position, np.zeros(n)
            report(problem)
            head = (time.perf_counter(), serial, streamer.stopping, streamer.at_rest, active, link_ok, fb_time)
            write_row(ring[index % rows], n, head, q_cmd, dq_cmd, q_meas, dq_meas)
            index += 1
            counter[0] = index  # written after the row: a reader never sees a half-written row
            pacer.wait()  # fell behind by over a period: re-anchored (the parent counts the gap)
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return 0
    except Exception as exc:  # a Ruckig error, a bad message: the parent reads why before it sees the exit
        report(f"servo loop: {_described(exc)}")
        return 1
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
    return _servo_main(conn, reply, shm_name, spec)


if __name__ == "__main__":
    sys.exit(main())
