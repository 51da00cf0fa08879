"""Build the teleoperation parts from a config document (the daemon's and ``vitac record``'s ``teleop:`` section).

``teleop:`` keys: ``leader`` (``sim`` | ``dynamixel`` | ``spacemouse``; default ``sim`` on the
simulator, required on a robot), the leader's own section (``dynamixel: {...}``,
``spacemouse: {...}``: the backends' config models), ``haptics`` (``{port: /dev/ttyACM0, ...}``
for the serial vibration board; absent = the leader's own motors or none), ``settings``
(:class:`~vitac.runtime.teleop.teleop_config.TeleopConfig` fields) and ``recording``
(:class:`~vitac.runtime.teleop.recording.RecordingConfig` defaults).
"""
from __future__ import annotations

from typing import Any

from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError
from vitac.runtime.teleop.haptic_alerts import HapticAlerts
from vitac.runtime.teleop.leader import Leader
from vitac.runtime.teleop.leader_source import LeaderSource
from vitac.runtime.teleop.teleop_config import TeleopConfig

__all__ = ["build_leader", "build_haptics", "build_leader_source", "LEADER_KINDS"]

LEADER_KINDS = ("sim", "dynamixel", "spacemouse")


def build_leader(doc: dict[str, Any], plant) -> Leader:
    """The configured leader (not yet connected).

    Raises:
        ConfigError: an unknown kind, ``sim`` on a robot, or a bad backend field.
    """
    kind = doc.get("leader", "sim" if plant.sim else None)
    if kind not in LEADER_KINDS:
        raise ConfigError("teleop.leader", kind, f"one of {LEADER_KINDS}")
    if kind == "sim":
        if not plant.sim:
            raise ConfigError("teleop.leader", kind, "a real leader (dynamixel or spacemouse) on a robot")
        from vitac.runtime.teleop.sim_leader import SimLeader

        return SimLeader(plant, **(doc.get("sim") or {}))
    if kind == "dynamixel":
        from vitac.runtime.teleop.dynamixel_leader import DynamixelLeader, DynamixelLeaderConfig

        return DynamixelLeader(build_config(DynamixelLeaderConfig, doc.get("dynamixel") or {}))
    from vitac.runtime.teleop.spacemouse_leader import SpaceMouseConfig, SpaceMouseLeader

    return SpaceMouseLeader(build_config(SpaceMouseConfig, doc.get("spacemouse") or {}))


def build_haptics(doc: dict[str, Any]):
    """The serial vibration board when ``teleop.haptics`` is set, else None (not yet connected)."""
    haptics = doc.get("haptics")
    if not haptics:
        return None
    from vitac.runtime.teleop.serial_haptics import SerialHaptics, SerialHapticsConfig

    return SerialHaptics(build_config(SerialHapticsConfig, haptics))


def build_leader_source(doc: dict[str, Any], controller) -> LeaderSource:
    """Leader, haptics and alert rule, connected, behind the action-source interface."""
    settings = build_config(TeleopConfig, doc.get("settings") or {})
    leader = build_leader(doc, controller.plant)
    leader.connect()
    device = build_haptics(doc)
    if device is not None:
        device.connect()
    pad = controller.plant.env.pad if controller.plant.sim else None
    from vitac.runtime.tactile import TactilePad

    pad = pad if pad is not None else TactilePad()
    alerts = HapticAlerts(settings, pad_half_height_px=pad.image_height_px / 2.0, pad_centre_px=tuple(pad.centre_px))
    return LeaderSource(leader, controller.kin, settings, alerts=alerts, device=device)
