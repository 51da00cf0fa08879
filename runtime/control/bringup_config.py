"""Settings of the bring-up motions: the pre-trace sequence, home and park (``controller.bringup``).

Defaults and why:

- ``move_speed_fraction = 0.15`` of each joint's rated speed (YuMi: 180 deg/s for joints
  1-4, 400 deg/s for 5-7, so 27 and 60 deg/s) and ``move_max_tcp_speed_mps = 0.1``: an
  approach from anywhere in the workspace takes a few seconds and an operator at the
  emergency stop can follow it; a quarter of the tracing cap (0.4 m/s).
- ``tracking_tolerance_rad = 0.1``: the arm's measured position lags its command by a few
  servo periods (under 0.01 rad at these speeds); ten times that means it is blocked or not
  under EGM control, and the move brakes.
- ``grasp_open_m = 0.02`` (the YuMi gripper strokes 25 mm): open enough to pass around a
  cable or a towel hem. ``grasp_close_m = 0``: squeeze; the fingers stop on the object.
- ``settle_s = 0.6``: the YuMi smart gripper closes its 20 mm in about 0.4 s.
- ``home_joints_rad``/``park_joints_rad``: None = the kinematics' ready posture
  (both grippers 0.2 m above the table, far from limits and singularities); park may be
  set to a tucked posture of the lab's own. ``start_joints_rad``: the grasp posture a
  pre-trace moves to on a real robot (teach it once, jog both arms to the object and read
  the joints); the simulator uses its scene's grasp.
"""
from __future__ import annotations

import math

from pydantic import Field, field_validator

from vitac.runtime.config import ConfigModel

__all__ = ["BringUpConfig"]


class BringUpConfig(ConfigModel):
    """Bring-up motion settings (module docstring for the defaults).

    Attributes:
        move_speed_fraction: joint speed limit of a move, fraction of the rated speeds.
        move_max_tcp_speed_mps: TCP speed cap of a move, both arms [m/s].
        tracking_tolerance_rad: measured-vs-commanded joint error that aborts a move [rad].
        grasp_open_m: gripper opening before the approach and for the reference frame [m].
        grasp_close_m: gripper command to close on the object [m].
        settle_s: wait after a gripper command [s].
        home_joints_rad: (14,) home posture [rad]; None = the ready posture.
        park_joints_rad: (14,) park posture [rad]; None = the home posture.
        start_joints_rad: (14,) grasp posture of the pre-trace on hardware [rad].
    """

    move_speed_fraction: float = Field(0.15, gt=0.0, le=1.0)
    move_max_tcp_speed_mps: float = Field(0.1, gt=0.0, le=0.4)
    tracking_tolerance_rad: float = Field(0.1, gt=0.0, le=1.0)
    grasp_open_m: float = Field(0.02, ge=0.0, le=0.025)
    grasp_close_m: float = Field(0.0, ge=0.0, le=0.025)
    settle_s: float = Field(0.6, ge=0.0, le=10.0)
    home_joints_rad: tuple[float, ...] | None = None
    park_joints_rad: tuple[float, ...] | None = None
    start_joints_rad: tuple[float, ...] | None = None

    @field_validator("home_joints_rad", "park_joints_rad", "start_joints_rad")
    @classmethod
    def _posture(cls, v):
        if v is not None and (len(v) != 14 or not all(math.isfinite(x) for x in v)):
            raise ValueError(f"expected 14 finite joint positions [rad] (left arm 1-7, right arm 1-7), got {list(v)}")
        return v
