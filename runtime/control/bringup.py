"""Bring-up motions around a trace: the pre-trace sequence, home and park.

A real user never starts a trace with the arm already in place. The **pre-trace** takes
both arms from wherever they are to a grasp:

1. ``open``: both grippers open to ``grasp_open_m`` *before* the approach, so closed
   fingers never land on the object (the issue lists the opening after the move; opening
   first is the safer order and reaches the same state);
2. ``move``: a slow, checked joint move from the measured posture to the start posture
   (:mod:`vitac.runtime.control.joint_move`, every streamed tick planned and checked for
   joint limits, TCP speed and capsule collisions);
3. ``reference``: the tactile frame of the untouched gel (grippers open, no contact)
   becomes the contact extractor's reference;
4. ``close``: the grippers close on the object and settle;
5. ``contact``: the sliding gripper must feel the object (the extractor finds a contact),
   else the sequence stops there and no trace starts.

``home`` and ``park`` are the move step alone, to the configured postures. Each step's
outcome is a :class:`BringUpStep` (ok, or why not), collected in a :class:`BringUpReport`.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from vitac.runtime.control.bringup_config import BringUpConfig
from vitac.runtime.control.joint_move import MoveLimits, MoveRefused, plan_joint_move
from vitac.runtime.control.move_stream import stream_move
from vitac.runtime.errors import ControllerError

__all__ = ["BringUpStep", "BringUpReport", "BringUp", "MOVE_TARGETS"]

#: what a move can go to
MOVE_TARGETS = ("start", "home", "park")


@dataclasses.dataclass(frozen=True)
class BringUpStep:
    """One step's outcome: ``name``, ``ok``, ``detail`` (what happened, or why not), ``duration_s``, ``data``."""

    name: str
    ok: bool
    detail: str
    duration_s: float = 0.0
    data: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class BringUpReport:
    """The steps of one sequence, in order; ``ok`` when every step was."""

    what: str
    steps: list[BringUpStep] = dataclasses.field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.steps) and all(s.ok for s in self.steps)

    def to_dict(self) -> dict[str, Any]:
        return {"what": self.what, "ok": self.ok, "steps": [dataclasses.asdict(s) for s in self.steps]}

    def format(self) -> str:
        lines = [f"{self.what}: {'ok' if self.ok else 'FAILED'}"]
        lines += [f"  {'ok ' if s.ok else 'NO '} {s.name:<10} {s.detail}" for s in self.steps]
        return "\n".join(lines)


class BringUp:
    """Runs bring-up motions on a plant (the controller calls it while no trace runs).

    Args:
        plant: the plant (robot, cameras, clock).
        kinematics: the YuMi kinematics.
        limits: the move limits (speeds already scaled to the bring-up fraction).
        config: the bring-up settings.
        collision: the capsule collision model (None = not checked).
        extractor: the contact extractor (its reference is set by the pre-trace).
        realtime: wall-clock pacing (False: the simulated clock).
        servo: the servo process owning the robot link, or None.
        should_abort: polled every tick of a move (a stop request).
    """

    def __init__(self, plant, kinematics, limits: MoveLimits, config: BringUpConfig, collision, extractor,
                 realtime: bool, servo=None, should_abort: Callable[[], bool] = lambda: False):
        self.plant, self.kin, self.limits, self.config = plant, kinematics, limits, config
        self.collision, self.extractor, self.realtime, self.servo = collision, extractor, realtime, servo
        self.should_abort = should_abort

    # ------------------------------------------------------------------ postures
    def posture(self, target: str) -> np.ndarray:
        """The joint posture of ``start``, ``home`` or ``park`` (14,) [rad].

        Raises:
            ControllerError: an unknown target, or ``start`` with no posture configured on hardware.
        """
        c = self.config
        if target == "home":
            return np.asarray(c.home_joints_rad, float) if c.home_joints_rad else self.kin.ready_posture()
        if target == "park":
            return np.asarray(c.park_joints_rad, float) if c.park_joints_rad else self.posture("home")
        if target == "start":
            q = self.plant.start_posture()
            if q is None and c.start_joints_rad is None:
                raise ControllerError("no start posture: set controller.bringup.start_joints_rad (14 joints [rad], "
                                      "the grasp posture taught on the robot)")
            return np.asarray(q if q is not None else c.start_joints_rad, float)
        raise ControllerError(f"unknown move target {target!r}; expected one of {MOVE_TARGETS}")

    # ------------------------------------------------------------------ steps
    def move(self, target: str) -> BringUpStep:
        """Plan, check and stream a move to ``target`` from the measured posture."""
        t0 = time.monotonic()
        state = self.plant.robot.read_state()
        if not state.connected:
            return BringUpStep("move", False, f"to {target}: no fresh robot feedback; nothing moved")
        speed = float(np.max(np.abs(state.joint_velocities)))
        if speed > 0.05:
            return BringUpStep("move", False, f"to {target}: the arm is moving ({speed:.2f} rad/s); a move starts "
                                              "from rest")
        try:
            goal = self.posture(target)
            plan = plan_joint_move(self.kin, np.asarray(state.joint_positions, float), goal, self.limits,
                                   self.collision, what=target)
        except MoveRefused as exc:
            return BringUpStep("move", False, f"refused, nothing moved: {exc}", data={"check": exc.check, **exc.data})
        except ControllerError as exc:
            return BringUpStep("move", False, str(exc))
        data = {"duration_s": plan.duration_s, "max_tcp_speed_mps": plan.max_tcp_speed_mps,
                "min_clearance_m": plan.min_clearance_m, "min_clearance_pair": plan.min_clearance_pair,
                "ticks": len(plan.positions) - 1}
        outcome = stream_move(self.plant, plan, self.limits, realtime=self.realtime, servo=self.servo,
                              tracking_tolerance_rad=self.config.tracking_tolerance_rad,
                              should_abort=self.should_abort)
        data.update(ticks_sent=outcome.ticks_sent, max_tracking_error_rad=outcome.max_tracking_error_rad)
        took = time.monotonic() - t0
        if not outcome.completed:
            return BringUpStep("move", False, f"to {target}: braked to rest: {outcome.reason}", took, data)
        pair = " / ".join(plan.min_clearance_pair) if plan.min_clearance_pair else "-"
        return BringUpStep("move", True, f"to {target} in {plan.duration_s:.2f} s, TCP <= "
                           f"{plan.max_tcp_speed_mps:.3f} m/s, closest {plan.min_clearance_m * 1e3:.0f} mm ({pair})",
                           took, data)

    def grippers(self, name: str, opening_m: float) -> BringUpStep:
        t0 = time.monotonic()
        try:
            self.plant.robot.command_grippers(np.full(2, opening_m))
        except ControllerError as exc:
            return BringUpStep(name, False, f"gripper command failed: {exc}")
        self._settle(self.config.settle_s)
        got = np.asarray(self.plant.robot.read_state().gripper, float)
        return BringUpStep(name, True, f"grippers to {opening_m * 1e3:.0f} mm (reading {got[0] * 1e3:.1f} / "
                           f"{got[1] * 1e3:.1f} mm)", time.monotonic() - t0, {"openings_m": got.tolist()})

    def reference(self) -> BringUpStep:
        frame = self.plant.read_frames().get("tactile")
        if frame is None:
            return BringUpStep("reference", False, "no tactile image (is the tactile camera running?)")
        if hasattr(self.extractor, "set_reference"):
            self.extractor.set_reference(frame.image)
        return BringUpStep("reference", True, f"untouched-gel frame {frame.index} is the contact reference")

    def confirm_contact(self) -> BringUpStep:
        frame = self.plant.read_frames().get("tactile")
        found = None if frame is None else self.extractor.extract(frame.image)
        if found is None:
            return BringUpStep("contact", False, "no tactile contact after closing: the sliding gripper does not "
                                                 "feel the object (check the start posture and the object)")
        return BringUpStep("contact", True, f"contact at ({found.u:.0f}, {found.v:.0f}) px",
                           data={"u": float(found.u), "v": float(found.v)})

    # ------------------------------------------------------------------ sequences
    def pretrace(self) -> BringUpReport:
        """open -> move to start -> reference -> close -> contact; stops at the first failing step."""
        report = BringUpReport("pre-trace")
        steps = (lambda: self.grippers("open", self.config.grasp_open_m), lambda: self.move("start"),
                 self.reference, lambda: self.grippers("close", self.config.grasp_close_m), self.confirm_contact)
        for step in steps:
            report.steps.append(step())
            if not report.steps[-1].ok:
                break
        return report

    def go(self, target: str) -> BringUpReport:
        """``home`` or ``park`` (or ``start``): the move alone."""
        report = BringUpReport(target)
        report.steps.append(self.move(target))
        return report

    def _settle(self, seconds: float) -> None:
        if not self.plant.sim:  # the robot's own controller holds the arm while the fingers move
            time.sleep(seconds)
            return
        robot = self.plant.robot
        state = robot.read_state()
        for _ in range(int(round(seconds / robot.servo_period))):  # the simulator: hold and step
            robot.command_joints(np.asarray(state.joint_positions, float))
            self.plant.advance()
            if self.realtime:
                time.sleep(robot.servo_period)
