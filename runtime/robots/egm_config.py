"""The EGM backend's settings (``robot:`` in the daemon's ``robot.yaml``), every quantity with its unit."""
from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from vitac.runtime.config import ConfigModel

__all__ = ["EgmConfig"]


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
        max_step_velocity_scale: the per-command step clip, per joint, is the description's
            joint speed x ``servo_period_s`` x this (1.05: 0.0132 rad per 4 ms on joints 1, 2,
            7, 3 at 180 deg/s, 0.0293 rad on 4, 5, 6 at 400 deg/s). Above 1 so that a stream at
            the full rated speed (``velocity_scale`` <= 1 in the controller; Ruckig's own
            rounding) is never distorted, close to 1 so a runaway command never asks more than
            the arm can do (the controller's supervision would stop it with a motion error).
        max_step_rad: an extra absolute cap on one command's change [rad] (None = only the
            speed-derived clip; older files with ``max_step``/``max_step_rad`` 0.02 still load,
            the smaller of the two applies).
        gripper_assumed_m: openings (left, right) reported while there is no RWS gripper
            feedback [m]; the policy's state needs a value (a pinching SmartGripper reads
            about the object's thickness: set it to what the demonstrations recorded).
        rws_url: RWS base URL for the grippers (``http://192.168.125.1``); None = hold.
        rws_user: RWS user name.
        rws_password: RWS password.
        rws_timeout_s: connect and read timeout of every RWS request [s] (1 s: an IRC5 answers
            a RAPID variable write in tens of ms, the Digest handshake adds one round trip;
            a controller silent for a second is gone, and the caller must fault, not hang).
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
    max_step_velocity_scale: float = Field(1.05, gt=0.0, le=1.5)
    max_step_rad: float | None = Field(None, gt=0.0)
    gripper_assumed_m: tuple[float, float] = (0.0, 0.0)
    rws_url: str | None = None
    rws_user: str = "Default User"
    rws_password: str = "robotics"
    rws_timeout_s: float = Field(1.0, gt=0.0)
