"""The controller's bring-up motions: home, park and the pre-trace, with the state ``moving``.

A mixin of :class:`~vitac.runtime.control.tracing_controller.TracingController` (it uses the
controller's plant, kinematics, config, extractor, lock, state, bus and servo process): each
motion is refused while a trace or another motion runs or a fault is latched, runs with the
state ``moving`` (``stop`` brakes it), and publishes its step report as a ``bringup`` event.
The motions themselves are :mod:`vitac.runtime.control.bringup`.
"""
from __future__ import annotations

from vitac.runtime.control.config import TraceParams
from vitac.runtime.control.states import ControllerState, StartRefused
from vitac.runtime.errors import ControllerError

__all__ = ["BringUpMotions"]


class BringUpMotions:
    """``move(target)`` and ``prepare(params)`` for the tracing controller (module docstring)."""

    def _bringup(self, servo):
        from vitac.runtime.control.bringup import BringUp
        from vitac.runtime.control.joint_move import MoveLimits
        from vitac.runtime.kinematics.collision import CollisionModel

        cfg, b = self.config, self.config.bringup
        if self._collision is None and cfg.collision_margin_m is not None:
            self._collision = CollisionModel(self.kin, table_z_m=cfg.table_z_m)
        margin = cfg.joint_limit_margin_rad
        limits = MoveLimits(self.kin.velocity_limit * b.move_speed_fraction,
                            cfg.max_joint_acceleration_radps2 * b.move_speed_fraction,
                            cfg.max_joint_jerk_radps3 * b.move_speed_fraction, self.kin.lower + margin,
                            self.kin.upper - margin, b.move_max_tcp_speed_mps, cfg.collision_margin_m,
                            cfg.servo_period_s)
        return BringUp(self.plant, self.kin, limits, b, self._collision, self.extractor, self.realtime, servo,
                       should_abort=lambda: self._move_abort)

    def _motion(self, what: str, body):
        """Run a bring-up motion with the state MOVING (refused while a trace runs or a fault is latched)."""
        with self._lock:
            if self._closed:
                raise StartRefused("the controller is closed", self._state)
            if self._state in (ControllerState.RUNNING, ControllerState.STOPPING, ControllerState.MOVING):
                raise StartRefused(f"cannot {what}: the controller is {self._state.value}", self._state)
            if self._state == ControllerState.FAULT:
                raise StartRefused(f"cannot {what}: a fault is latched ({self._fault.kind.value}); reset it first",
                                   self._state)
            self._move_abort, previous = False, self._state
            self._state = ControllerState.MOVING
        self.bus.publish("state", state=ControllerState.MOVING.value, reason=what)
        try:
            servo = self._servo_for_run()
            report = body(self._bringup(servo if servo is not None and servo.owns_robot else None))
        finally:
            with self._lock:
                self._state = previous if previous != ControllerState.MOVING else ControllerState.IDLE
        self.last_bringup = report
        self.bus.publish("bringup", **report.to_dict())
        self.bus.publish("state", state=self._state.value, reason=f"{what} {'done' if report.ok else 'failed'}")
        return report

    def move(self, target: str):
        """Move both arms to ``home``, ``park`` or ``start`` (slow, checked; blocking).

        Returns:
            A :class:`~vitac.runtime.control.bringup.BringUpReport`.

        Raises:
            StartRefused: a trace or another motion is running, or a fault is latched.
        """
        def body(bringup):
            try:
                self.plant.robot.reanchor()
            except ControllerError as exc:
                from vitac.runtime.control.bringup import BringUpReport, BringUpStep

                return BringUpReport(target, [BringUpStep("move", False, f"no fresh robot feedback: {exc}")])
            return bringup.go(target)

        return self._motion(f"move to {target}", body)

    def prepare(self, params: TraceParams | None = None):
        """The pre-trace sequence (open, move to start, reference, close, contact); blocking.

        In the simulator the scene is laid out staged (robot at the ready posture, grippers
        open, the object waiting); a following :meth:`start` traces that scene.

        Returns:
            A :class:`~vitac.runtime.control.bringup.BringUpReport`.
        """
        params = params if params is not None else TraceParams()

        def body(bringup):
            self.plant.begin(self.seed + self._runs_started, params.object_label, staged=True)
            report = bringup.pretrace()
            self._scene_prepared = report.ok
            return report

        return self._motion("pre-trace", body)

