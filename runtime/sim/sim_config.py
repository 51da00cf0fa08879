"""Configuration of the tracing simulator: geometry, mechanics thresholds, sensors, robot lag.

Every parameter is named with its unit. World frame = the robot base (URDF ``world``),
table surface at ``z = 0``, ``x`` away from the robot, ``y`` to the robot's left. The black
pad is a rectangle on the table in front of the robot; the left gripper holds the object's
end at ``p_0``; the right gripper starts pinching the object ``start_arc_length_m`` from
``p_0`` along the (nominal) tracing direction ``-y`` and slides toward the free end.
"""
from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.tactile import TactilePad

__all__ = ["SimConfig", "SimRobotConfig", "sim_config_for"]


class SimRobotConfig(ConfigModel):
    """The simulated robot's servo loop: tracking lag and gripper actuation.

    Attributes:
        servo_rate_hz: servo (physics) rate in [Hz] (250 Hz = ABB EGM).
        tracking_time_constant_s: first-order lag of each joint toward its commanded
            position in [s] (with the commanded velocity as feed-forward).
        gripper_time_constant_s: first-order lag of the gripper opening in [s].
        gripper_speed_max_m_s: maximum gripper opening speed in [m/s].
        gripper_max_opening_m: widest opening of the YuMi smart gripper in [m] (2 x 25 mm).
    """

    servo_rate_hz: float = Field(250.0, gt=0, le=2000)
    tracking_time_constant_s: float = Field(0.015, gt=0, le=1.0)
    gripper_time_constant_s: float = Field(0.04, gt=0, le=2.0)
    gripper_speed_max_m_s: float = Field(0.05, gt=0, le=1.0)
    gripper_max_opening_m: float = Field(0.05, gt=0, le=0.2)

    @property
    def servo_period_s(self) -> float:
        """Servo period in [s]."""
        return 1.0 / self.servo_rate_hz


class SimConfig(ConfigModel):
    """Everything the world, its sensors and the simulated robot need, with units.

    Geometry:
        p0_m: nominal fixed point ``p_0`` (the left TCP) in the world [m].
        p0_jitter_m: half-range of the seeded uniform jitter of ``p_0`` per axis [m].
        nominal_direction: nominal tracing direction (unit after normalising) [-].
        yaw_deviation_max_rad: half-range of the seeded yaw of the object's true direction
            about world ``z`` [rad].
        pitch_deviation_max_rad: half-range of the seeded pitch (rise/fall) of the true
            direction [rad]; a gripper moving straight along the nominal direction sees the
            contact drift across the finger by ``sin(pitch)`` per metre traced.
        start_arc_length_m: arc length of the right gripper's first contact from ``p_0`` [m].
        start_offset_max_m: half-range of the seeded initial offset of the object in the
            finger (along the pad's ``v``) [m].
        pad_rect_m: the black table pad ``(x_min, x_max, y_min, y_max)`` [m].
        heap_spread_m: radius scale of the crumpled heap of the untraced part [m].
        heap_beyond_m: the heap's centre lies this far beyond the grippers' path along
            world ``x`` (away from the robot, where the top camera sees it) [m].

    Mechanics:
        slack_tolerance_m: moving back toward ``p_0`` by more than this slackens the traced
            segment (the arc length never decreases) [m].
        drift_gain_m2_kg: 2D hem drift toward the finger opening per metre slid, per
            (kg/m of object / friction coefficient) [m^2/kg]:
            ``drift_per_slide = drift_gain * mass_per_length / friction`` [m/m].
        drift_creep_m_s_per_kg_m: drift while the gripper holds still, per (kg/m / friction)
            [m^2/(kg s)]: ``creep = drift_creep * mass_per_length / friction`` [m/s].
        snag_rate_per_m: snags (the object catching and jumping across the finger) per metre
            slid per unit friction coefficient [1/m].
        snag_shift_std_m: std of a snag's sudden shift along the pad's ``v`` [m].
        drop_margin_m: the object drops when the band's centre line is farther than the
            sensing region's half-height plus this margin from the pad centre [m].
        grip_clearance_m: the object drops when the right gripper opens wider than the
            object's thickness plus this clearance [m].
        min_hold_length_m: the grasp is lost (over-tracing) when less than this length of
            object remains between the fingers past the free end [m].
        min_contact_area_m2: smaller imprints count as no contact [m^2].
        gripper_distance_min_m: left/right TCP closer than this is a gripper-gripper
            collision [m].
        fingertip_length_m: distance from the TCP to the fingertips along the gripper's z
            axis [m]; fingertips below ``table_margin_m`` are a table collision.
        table_margin_m: height above the table under which the fingertips collide [m].
        grasp_tolerance_m: a staged object (pre-trace) is grasped when both grippers close
            within this distance of their start poses [m].

    Sensors:
        pad: the tactile sensing region (its image size is the tactile render size).
        top_size_px: top-camera image ``(width, height)`` [px].
        top_view_centre_m: world ``(x, y)`` at the top image centre [m].
        top_view_size_m: table extent covered by the shorter image side [m].
        top_camera_height_m: height of the top camera's pinhole above the table [m].
        top_noise_std: top-camera pixel noise standard deviation [grey levels].
        tactile_noise_std: tactile pixel noise standard deviation [grey levels].
        tactile_markers: draw GelSight dot markers on the gel.
        marker_spacing_m: marker grid spacing [m].
        marker_radius_m: marker dot radius [m].
        noise_bank_size: number of pre-drawn noise frames per camera (a seeded one is picked
            per frame, so noise costs no random draws per pixel at run time) [-].
        top_camera_delay_s: exposure-to-arrival delay of the top camera [s] (0: the picture
            of now; a USB camera is typically 0.05-0.15 s).
        tactile_camera_delay_s: the same for the tactile camera [s].
        camera_stamp: ``capture`` (frames carry their exposure time, as a camera whose
            latency is known) or ``arrival`` (stamped when read: the latency is hidden).

    Robot:
        robot: servo loop settings (:class:`SimRobotConfig`).

    Engine:
        engine: ``geometric`` (the mechanism-level world of ``docs/simulator.md``, the fast
            default) or ``mujoco`` (physics: :mod:`vitac.runtime.sim.mujoco`, the ``sim``
            extra; ``docs/simulator-mujoco.md``).
    """

    p0_m: tuple[float, float, float] = (0.42, 0.10, 0.12)
    p0_jitter_m: float = Field(0.01, ge=0, le=0.05)
    nominal_direction: tuple[float, float, float] = (0.0, -1.0, 0.0)
    yaw_deviation_max_rad: float = Field(math.radians(6.0), ge=0, le=math.radians(30))
    pitch_deviation_max_rad: float = Field(math.radians(3.0), ge=0, le=math.radians(20))
    start_arc_length_m: float = Field(0.06, gt=0.02, le=0.2)
    start_offset_max_m: float = Field(0.002, ge=0, le=0.01)
    pad_rect_m: tuple[float, float, float, float] = (0.18, 0.62, -0.40, 0.26)
    heap_spread_m: float = Field(0.08, gt=0, le=0.3)
    heap_beyond_m: float = Field(0.08, ge=-0.3, le=0.3)

    slack_tolerance_m: float = Field(0.001, ge=0, le=0.05)
    drift_gain_m2_kg: float = Field(0.12, ge=0, le=10.0)
    drift_creep_m_s_per_kg_m: float = Field(0.002, ge=0, le=1.0)
    snag_rate_per_m: float = Field(4.0, ge=0, le=100)
    snag_shift_std_m: float = Field(0.0012, ge=0, le=0.01)
    drop_margin_m: float = Field(0.0, ge=-0.01, le=0.01)
    grip_clearance_m: float = Field(0.001, ge=0, le=0.02)
    min_hold_length_m: float = Field(0.001, ge=0, le=0.02)
    min_contact_area_m2: float = Field(2.0e-6, gt=0, le=1e-4)
    gripper_distance_min_m: float = Field(0.045, ge=0, le=0.3)
    fingertip_length_m: float = Field(0.015, ge=0, le=0.1)
    table_margin_m: float = Field(0.0, ge=-0.05, le=0.1)
    grasp_tolerance_m: float = Field(0.003, gt=0.0, le=0.02)

    pad: TactilePad = Field(default_factory=TactilePad)
    top_size_px: tuple[int, int] = (480, 480)
    top_view_centre_m: tuple[float, float] = (0.40, -0.08)
    top_view_size_m: float = Field(0.72, gt=0.05, le=3.0)
    top_camera_height_m: float = Field(1.2, gt=0.3, le=5.0)
    top_noise_std: float = Field(2.0, ge=0, le=50)
    tactile_noise_std: float = Field(2.5, ge=0, le=50)
    tactile_markers: bool = True
    marker_spacing_m: float = Field(0.002, gt=0.0002, le=0.01)
    marker_radius_m: float = Field(0.00022, gt=0, le=0.002)
    noise_bank_size: int = Field(8, ge=1, le=64)
    top_camera_delay_s: float = Field(0.0, ge=0.0, le=1.0)
    tactile_camera_delay_s: float = Field(0.0, ge=0.0, le=1.0)
    camera_stamp: Literal["capture", "arrival"] = "capture"

    robot: SimRobotConfig = Field(default_factory=SimRobotConfig)
    engine: Literal["geometric", "mujoco"] = "geometric"

    @model_validator(mode="after")
    def _valid(self) -> "SimConfig":
        d = self.nominal_direction
        if math.sqrt(sum(c * c for c in d)) < 1e-6:
            raise ValueError(f"nominal_direction must be non-zero (got {d})")
        x0, x1, y0, y1 = self.pad_rect_m
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"pad_rect_m must be (x_min < x_max, y_min < y_max) (got {self.pad_rect_m})")
        if min(self.top_size_px) < 16 or max(self.top_size_px) > 4096:
            raise ValueError(f"top_size_px must be within 16..4096 px (got {self.top_size_px})")
        if self.pad.image_width_px < 16 or self.pad.image_height_px < 16:
            raise ValueError(f"pad image must be at least 16 px per side (got {self.pad.image_width_px}x"
                             f"{self.pad.image_height_px})")
        return self

    @property
    def servo_period_s(self) -> float:
        """Physics/servo period in [s]."""
        return self.robot.servo_period_s


def sim_config_for(image_size: int = 480, tactile_size: int | None = None, base: SimConfig | None = None) -> SimConfig:
    """A :class:`SimConfig` rendering the top camera at ``image_size`` and the tactile image at ``tactile_size``.

    Args:
        image_size: top image side [px].
        tactile_size: tactile image side [px] (default ``image_size``); the pad's metric extent is kept.
        base: configuration to start from (default :class:`SimConfig`).
    """
    base = base if base is not None else SimConfig()
    t = int(tactile_size if tactile_size is not None else image_size)
    pad: TactilePad = base.pad.resized(t, t)
    return base.model_copy(update={"pad": pad, "top_size_px": (int(image_size), int(image_size))})
