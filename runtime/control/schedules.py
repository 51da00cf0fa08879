"""Who calls a tracing run when: the thread schedules of the controller's clock modes.

A :class:`~vitac.runtime.control.tracing_run.TracingRun` knows nothing of threads; a
:class:`RunSchedule` drives it in one of four ways (docs/controller.md):

- ``lockstep`` (simulated clock, simulator only): one thread; every servo tick advances the
  simulator one period and a policy step runs whenever the simulated time reaches it.
  Deterministic for a seed and a modelled inference latency; tests and evaluation.
- ``sync`` (real time, ``inference_mode="sync"``): one thread paced at the servo rate by a
  :class:`~vitac.runtime.pacer.Pacer` that also runs the policy steps, inference
  inline (the synchronous comparison).
- ``servo thread`` (real time, async): a servo thread paced at the servo rate streams Ruckig
  samples; a step thread runs the policy steps; inference on the executor's thread.
- ``servo process`` (real time, async, ``servo_process``): the child streams; a plant thread
  forwards its rows to the robot every ~2 ms (off the servo CPU); a step thread as above.

While a real-time run is active the interpreter's GIL switch interval is lowered to 0.5 ms
so the servo thread gets the interpreter within a fraction of its period. Every crash of a
loop is a fault (``internal``), never a hanging state machine; the schedule calls
``on_finish(run)`` exactly once, after the run has finished.
"""
from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable

from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.control.inference import ThreadedExecutor, pin_thread
from vitac.runtime.pacer import Pacer
from vitac.runtime.control.states import ControllerState, Fault, FaultKind
from vitac.runtime.control.step_record import RunPhase
from vitac.runtime.control.tracing_run import TracingRun

__all__ = ["RunSchedule"]

log = logging.getLogger(__name__)

#: GIL switch interval while a real-time run is active [s]
SWITCH_INTERVAL_S = 0.0005
#: how often the plant thread forwards the servo process's rows [s]
PLANT_POLL_S = 0.002


class RunSchedule:
    """The threads of one run.

    Args:
        run: the run to drive.
        config: controller settings (mode, CPUs).
        realtime: wall-clock threads (True) or the simulated clock (False).
        executor: the real-time inference executor (the step thread waits on it while priming), or None.
        on_finish: called once with the run after :meth:`TracingRun.finish`.
    """

    def __init__(self, run: TracingRun, config: ControllerConfig, realtime: bool,
                 executor: ThreadedExecutor | None, on_finish: Callable[[TracingRun], None]):
        self.run, self.config, self.realtime, self.executor = run, config, realtime, executor
        self.on_finish = on_finish
        self.threads: list[threading.Thread] = []
        self._servo_started = threading.Event()
        self._old_switch: float | None = None

    @property
    def mode(self) -> str:
        """``lockstep``, ``sync``, ``servo thread`` or ``servo process``."""
        if not self.realtime:
            return "lockstep"
        if self.config.inference_mode == "sync":
            return "sync"
        return "servo process" if self.run.remote else "servo thread"

    def start(self) -> None:
        """Start the threads."""
        self.run.stop_requested = False
        mode = self.mode
        if mode == "lockstep":
            targets = [("vitac-lockstep", lambda: self._loop_single(paced=False))]
        elif mode == "sync":
            targets = [("vitac-sync-loop", lambda: self._loop_single(paced=True))]
        else:
            servo = (("vitac-plant", self._loop_plant) if mode == "servo process"
                     else ("vitac-servo", self._loop_servo))
            targets = [servo, ("vitac-steps", self._loop_steps)]
        if self.realtime:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.threads = [threading.Thread(target=fn, name=name, daemon=True) for name, fn in targets]
        for t in self.threads:
            t.start()

    # ------------------------------------------------------------------ shared
    def _check_stop_request(self) -> None:
        run = self.run
        if run.stop_requested and run.phase in (RunPhase.PRIMING, RunPhase.RUNNING):
            with run.lock:
                run.request_stop("stop", ControllerState.STOPPED, "stop requested")

    def _begin(self) -> bool:
        try:
            self.run.begin()
            return True
        except Exception as exc:  # a fault before the first tick: nothing moved
            fault = getattr(exc, "fault", None) or Fault(FaultKind.INTERNAL, f"{type(exc).__name__}: {exc}")
            self.run.trip(fault)
            self.run.phase = RunPhase.DONE
            return False

    def _finish(self) -> None:
        self.run.finish()
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
        self.on_finish(self.run)

    def _other_cpus(self) -> list[int] | None:
        """Servo-process mode: every CPU but the servo process's (None when that leaves none)."""
        if not self.config.servo_cpus or not hasattr(os, "sched_getaffinity"):
            return None
        others = sorted(os.sched_getaffinity(0) - set(self.config.servo_cpus))
        return others or None

    # ------------------------------------------------------------------ lockstep and sync
    def _loop_single(self, paced: bool) -> None:
        """Lockstep (paced=False) or the synchronous real-time loop (paced=True)."""
        run = self.run
        if paced:
            pin_thread(self.config.servo_cpus)
        try:
            if self._begin():
                clock = time.perf_counter if paced else run.plant.now
                pacer = Pacer(run.period_s)
                while not run.done:
                    self._check_stop_request()
                    if run.policy_due(run.plant.now()):
                        run.policy_step(run.plant.now())
                    run.servo_tick(clock())
                    if paced:
                        pacer.wait()
        except Exception as exc:  # never leave the state machine hanging
            log.exception("tracing loop crashed")
            run.trip(Fault(FaultKind.INTERNAL, f"loop crashed: {type(exc).__name__}: {exc}"))
        finally:
            self._finish()

    # ------------------------------------------------------------------ servo side
    def _servo_side(self, what: str, loop: Callable[[], None]) -> None:
        """Begin the run, run ``loop`` until it is done, then finish it (any crash is a fault)."""
        run = self.run
        try:
            if not self._begin():
                return
            self._servo_started.set()
            loop()
        except Exception as exc:
            log.exception("%s crashed", what)
            run.trip(Fault(FaultKind.INTERNAL, f"{what} crashed: {type(exc).__name__}: {exc}"))
            run.phase = RunPhase.DONE
        finally:
            self._servo_started.set()
            for t in self.threads:
                if t is not threading.current_thread():
                    t.join(timeout=30.0)
            self._finish()

    def _loop_servo(self) -> None:
        """Real-time servo thread: Ruckig sample and command every period on perf_counter deadlines."""
        pin_thread(self.config.servo_cpus)
        self._servo_side("servo thread", self._servo_ticks)

    def _servo_ticks(self) -> None:
        run, pacer = self.run, Pacer(self.run.period_s)
        while not run.done:
            self._check_stop_request()
            with run.lock:
                run.servo_tick(time.perf_counter())
            pacer.wait()

    def _loop_plant(self) -> None:
        """Servo-process mode: forward the child's command rows to the robot every ~2 ms."""
        # Off the servo CPU: on a kernel without PREEMPT_RT a long syscall of this process on
        # that CPU (an HDF5 write) would delay the servo process's wake-up.
        pin_thread(self._other_cpus())
        self._servo_side("plant thread", self._plant_rows)

    def _plant_rows(self) -> None:
        run = self.run
        while not run.done:
            self._check_stop_request()
            rows = run.streamer.read_new()
            if rows:
                with run.lock:
                    run.servo_rows(rows)
            elif not run.streamer.alive:
                why = run.streamer.failure()
                run.trip(Fault(FaultKind.LINK_LOST, "the servo process died" + (f": {why}" if why else "")))
                run.phase = RunPhase.DONE
                return
            time.sleep(PLANT_POLL_S)

    # ------------------------------------------------------------------ step side
    def _loop_steps(self) -> None:
        """Real-time step thread: a policy step whenever one is due on the plant clock."""
        run = self.run
        # with the servo process the servo CPU is the child's alone
        pin_thread(self._other_cpus() if run.remote else self.config.servo_cpus)
        self._servo_started.wait(30.0)
        try:
            while not run.done:
                now = run.plant.now()
                if run.phase is RunPhase.PRIMING:
                    run.policy_step(now)
                    if run.phase is RunPhase.PRIMING and self.executor is not None:
                        self.executor.wait(0.05)
                    continue
                if run.phase is not RunPhase.RUNNING:
                    time.sleep(0.005)
                    continue
                wait = run.next_step_time - now
                if wait > 0:
                    time.sleep(min(wait, 0.05))
                    continue
                run.policy_step(now)
        except Exception as exc:
            log.exception("step thread crashed")
            with run.lock:
                run.trip(Fault(FaultKind.INTERNAL, f"step thread crashed: {type(exc).__name__}: {exc}"))
