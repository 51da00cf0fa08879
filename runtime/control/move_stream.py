"""Stream a checked joint move to the robot, tick by tick, watching the feedback.

The samples of a :class:`~vitac.runtime.control.joint_move.JointMovePlan` are what leaves
for the robot:

- **in-process robot** (the simulator, the EGM driver): one ``command_joints(q_i, dq_i)``
  per servo period (the simulator steps one period after each, ``plant.advance``; in real
  time a :class:`~vitac.runtime.pacer.Pacer` keeps the period);
- **servo process**: it is re-anchored at the measured state and each sample is its target
  for the next period, so its Ruckig stream and per-tick guard reproduce the plan.

Every tick the measured state is read: a lost link (no fresh feedback for
``LINK_LOST_TICKS`` ticks in a row, 20 ms: the trace's ``max_servo_gap_s``), or a joint more than
``tracking_tolerance_rad`` behind its command (the arm is blocked, or the controller is not
following), aborts the move, as does ``should_abort()`` (a stop request). An abort brakes:
a jerk-limited stop from the current commanded state (Ruckig's velocity interface), also
streamed, so the arm is never left with a velocity step.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from vitac.runtime.control.joint_move import JointMovePlan, MoveLimits
from vitac.runtime.errors import ControllerError
from vitac.runtime.pacer import Pacer

__all__ = ["MoveOutcome", "stream_move", "braking_samples", "LINK_LOST_TICKS"]

#: consecutive ticks without fresh feedback that end a move
LINK_LOST_TICKS = 5


@dataclasses.dataclass(frozen=True)
class MoveOutcome:
    """How a streamed move ended.

    Attributes:
        completed: every sample was sent and the arm followed.
        ticks_sent: samples commanded (the braking ones included).
        max_tracking_error_rad: largest ``|measured - commanded|`` seen [rad].
        reason: why it ended early ("" when completed).
    """

    completed: bool
    ticks_sent: int
    max_tracking_error_rad: float
    reason: str = ""


def braking_samples(q: np.ndarray, dq: np.ndarray, limits: MoveLimits) -> tuple[np.ndarray, np.ndarray]:
    """Jerk-limited stop from ``(q, dq)``: (positions, velocities) sampled at the servo period."""
    from ruckig import ControlInterface, InputParameter, Ruckig, Trajectory

    n = q.size
    inp = InputParameter(n)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity = q.tolist(), dq.tolist()
    inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity = (np.asarray(limits.max_velocity, float) * 10).tolist()
    inp.max_acceleration = np.broadcast_to(np.asarray(limits.max_acceleration, float), (n,)).tolist()
    inp.max_jerk = np.broadcast_to(np.asarray(limits.max_jerk, float), (n,)).tolist()
    traj = Trajectory(n)
    Ruckig(n).calculate(inp, traj)
    steps = max(1, int(np.ceil(traj.duration / limits.period_s)))
    pos, vel = np.empty((steps, n)), np.empty((steps, n))
    for i in range(steps):
        p, v, _ = traj.at_time(min((i + 1) * limits.period_s, traj.duration))
        pos[i], vel[i] = np.clip(p, limits.lower, limits.upper), v
    vel[-1] = 0.0
    return pos, vel


def stream_move(plant, plan: JointMovePlan, limits: MoveLimits, *, realtime: bool, servo=None,
                tracking_tolerance_rad: float = 0.1, should_abort: Callable[[], bool] = lambda: False,
                on_tick: Callable[[np.ndarray], None] | None = None) -> MoveOutcome:
    """Send the plan's samples (module docstring); returns how it ended (never raises on an abort).

    Args:
        plant: the plant (its ``robot``; the simulator's is stepped with ``advance``).
        plan: the checked move.
        limits: its limits (for braking).
        realtime: pace at the servo period on the wall clock (False: the simulated clock).
        servo: the :class:`~vitac.runtime.control.servo_process.ServoProcess` owning the link, or None.
        tracking_tolerance_rad: largest accepted measured-vs-commanded joint error [rad].
        should_abort: polled every tick; True brakes to rest.
        on_tick: called with each commanded position (telemetry, tests).

    Raises:
        ControllerError: the first command cannot be sent (nothing moved).
    """
    robot = plant.robot
    pacer = Pacer(plan.period_s) if realtime else None
    worst, sent = 0.0, 0
    if servo is not None:
        servo.reset(plan.positions[0])
        servo.resume()

    def send(q: np.ndarray, dq: np.ndarray) -> None:
        if servo is not None:
            servo.set_target(q, dq, arrival_s=plan.period_s)
        else:
            robot.command_joints(q, dq)
        if on_tick is not None:
            on_tick(q)
        plant.advance()  # the simulator steps one period; hardware: nothing
        if pacer is not None:
            pacer.wait()

    if pacer is not None:
        pacer.start()
    reason = ""
    i, stale = 0, 0
    try:
        for i in range(1, len(plan.positions)):
            q, dq = plan.positions[i], plan.velocities[i]
            send(q, dq)
            sent += 1
            state = robot.read_state()
            stale = 0 if state.connected else stale + 1
            if stale >= LINK_LOST_TICKS:
                reason = f"robot link lost during the move (no fresh feedback for {stale} ticks)"
                break
            if stale:
                continue
            # the measured arm lags its command by the servo's tracking delay: compare it with
            # the command of a few ticks ago, where it should be by now
            lag = max(0, i - 3)
            err = float(np.max(np.abs(np.asarray(state.joint_positions, float) - plan.positions[lag])))
            worst = max(worst, err)
            if err > tracking_tolerance_rad:
                reason = (f"the arm does not follow: a joint is {err:.3f} rad from its command "
                          f"(tolerance {tracking_tolerance_rad:.3f} rad); blocked or not under EGM control?")
                break
            if should_abort():
                reason = "stop requested"
                break
        else:
            if servo is not None:
                _wait_rest(servo, realtime)
            return MoveOutcome(True, sent, worst)
        pos, vel = braking_samples(plan.positions[i], plan.velocities[i], limits)
        for q, dq in zip(pos, vel):
            send(q, dq)
            sent += 1
        if servo is not None:
            _wait_rest(servo, realtime)
        return MoveOutcome(False, sent, worst, reason)
    finally:
        if servo is not None:
            servo.pause()


def _wait_rest(servo, realtime: bool, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while realtime and not servo.at_rest and time.monotonic() < deadline:
        servo.read_new()
        time.sleep(0.004)
    if realtime and not servo.at_rest:
        raise ControllerError(f"the servo process did not come to rest within {timeout_s} s after the move")
