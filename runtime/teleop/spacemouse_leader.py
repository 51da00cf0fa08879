"""The SpaceMouse leader: a 3Dconnexion 6-DoF device, for labs without the replica (kind ``twist``).

Read through ``hidapi`` (``import hid``). HID input reports (SpaceNavigator / SpaceMouse
Compact layout):

- report 1: translation ``x, y, z`` as int16 little endian (bytes 1-6); newer devices
  (SpaceMouse Wireless / Pro) put the rotation in the same report (bytes 7-12, 13 bytes);
- report 2: rotation ``rx, ry, rz`` int16 LE (bytes 1-6);
- report 3: buttons, a bit mask (byte 1, bit 0 = left button, bit 1 = right button).

Device frame (the HID values): +x right, +y towards the operator, +z down (pushing the cap),
right-handed; rotations about those axes, right-hand rule. The device sends reports while the
cap is deflected and a zero report on release; a silence longer than ``axis_timeout_s`` zeros
the twist (a lost release report must not keep an arm moving).

Mapping (per axis ``a = raw / full_scale`` clipped to [-1, 1]):

    s(a)  = sign(a) * (|a| - d) / (1 - d)   for |a| > d (deadzone d), else 0
    v     = max_linear_mps  * (M @ s(t))                [m/s]  robot base frame
    w     = max_angular_radps * (det(M) M @ s(r))       [rad/s] robot base frame (pseudovector)

with ``M`` = :attr:`SpaceMouseConfig.device_to_base`, a signed permutation. The default is
an operator facing the robot across the table: device right = base +y (the robot's left),
towards the operator = base +x (the robot's front), down = base -z. The max speed is
``max_linear_mps`` per base axis (default 0.05 m/s: 1.7 mm per 30 Hz step, far under the
400 mm/s cap) and ``max_angular_radps`` (0.5 rad/s: 17 mrad per step); the leader source
integrates the twist into the driven arm's TCP pose target.

Buttons: ``deadman_button`` held = the follower may move (released: zero twist and
``deadman = False``). ``toggle_button``: a short press toggles the driven arm's gripper between
open (0.025 m) and closed (0 m); a press held ``long_press_s`` or longer switches the driven arm
(left <-> right), only while the deadman is released.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.teleop.leader import Leader, LeaderError, LeaderState

__all__ = ["SpaceMouseConfig", "SpaceMouseLeader", "parse_report", "GRIPPER_OPEN_M"]

GRIPPER_OPEN_M = 0.025
#: (vendor, product) of 3Dconnexion devices found when no path is given (0x256F: any product)
KNOWN_DEVICES = {(0x046D, p) for p in (0xC603, 0xC625, 0xC626, 0xC627, 0xC628, 0xC629, 0xC62B, 0xC631,
                                       0xC632, 0xC633, 0xC635, 0xC652)}
READS_PER_CALL = 64


def parse_report(report: list[int] | bytes) -> dict[str, Any]:
    """One HID input report as ``{"t": (3,)}``, ``{"r": (3,)}``, both, or ``{"buttons": int}``; {} if unknown."""
    data = bytes(report)
    if len(data) >= 13 and data[0] == 1:
        axes = np.frombuffer(data[1:13], "<i2").astype(float)
        return {"t": axes[:3], "r": axes[3:]}
    if len(data) >= 7 and data[0] in (1, 2):
        return {"t" if data[0] == 1 else "r": np.frombuffer(data[1:7], "<i2").astype(float)}
    if len(data) >= 2 and data[0] == 3:
        return {"buttons": int.from_bytes(data[1:], "little")}
    return {}


class SpaceMouseConfig(ConfigModel):
    """Attributes (module docstring for the maths):
        path: the hidraw path (``hid.enumerate()``'s ``path``); None: the first 3Dconnexion device.
        full_scale: raw value of a full deflection.
        deadzone: fraction of full scale ignored around rest.
        max_linear_mps / max_angular_radps: per base axis at full deflection [m/s], [rad/s].
        device_to_base: ``M``, rows = base axes, a signed permutation matrix.
        deadman_button / toggle_button: button bit numbers.
        long_press_s: a toggle press at least this long switches the arm [s].
        start_arm: the arm driven first.
        axis_timeout_s: zero the twist after this long without an axis report [s] (None: never).
    """

    path: str | None = None
    full_scale: float = Field(default=350.0, gt=0)
    deadzone: float = Field(default=0.1, ge=0, lt=1)
    max_linear_mps: tuple[float, float, float] = (0.05, 0.05, 0.05)
    max_angular_radps: tuple[float, float, float] = (0.5, 0.5, 0.5)
    device_to_base: list[list[int]] = Field(default_factory=lambda: [[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    deadman_button: int = Field(default=0, ge=0, le=31)
    toggle_button: int = Field(default=1, ge=0, le=31)
    long_press_s: float = Field(default=0.8, gt=0)
    start_arm: Literal["left", "right"] = "right"
    axis_timeout_s: float | None = Field(default=0.5, gt=0)

    @field_validator("max_linear_mps", "max_angular_radps")
    @classmethod
    def _limits(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(np.isfinite(x) and 0 <= x for x in v):
            raise ValueError("finite, non-negative per-axis limits")
        if max(v) > 0.4:
            raise ValueError("at most 0.4 (the follower's 400 mm/s cap; rad/s likewise)")
        return v

    @field_validator("device_to_base")
    @classmethod
    def _permutation(cls, v: list[list[int]]) -> list[list[int]]:
        m = np.asarray(v, float)
        if m.shape != (3, 3) or not np.all(np.isin(m, (-1, 0, 1))) or not np.allclose(np.abs(m) @ np.ones(3), 1) \
                or not np.allclose(np.abs(m).T @ np.ones(3), 1):
            raise ValueError("a 3 x 3 signed permutation matrix (one +1 or -1 per row and column)")
        return v


class SpaceMouseLeader(Leader):
    """The SpaceMouse (module docstring).

    Args:
        config: device and mapping.
        device_factory: makes a hidapi ``device`` (``open_path``, ``read(n, timeout_ms)``, ``close``); tests inject a fake.
        enumerate_fn: ``hid.enumerate`` (used when ``config.path`` is None).
        clock: monotonic time [s].
    """

    name, kind = "spacemouse", "twist"

    def __init__(self, config: SpaceMouseConfig, device_factory: Callable[[], Any] | None = None,
                 enumerate_fn: Callable[[], list[dict[str, Any]]] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.config, self.clock = config, clock
        self._factory, self._enumerate = device_factory, enumerate_fn
        self.port = config.path or "spacemouse"
        self._device: Any = None
        m = np.asarray(config.device_to_base, float)
        self._m_lin, self._m_rot = m, np.linalg.det(m) * m
        self.arm = config.start_arm
        self.grippers = np.full(2, GRIPPER_OPEN_M)
        self._t, self._r, self._buttons = np.zeros(3), np.zeros(3), 0
        self._last_axes = 0.0
        self._press_at: float | None = None

    def connect(self) -> None:
        try:
            factory, enumerate_fn = self._factory, self._enumerate
            if factory is None or (enumerate_fn is None and self.config.path is None):
                import hid
                factory, enumerate_fn = factory or hid.device, enumerate_fn or hid.enumerate
        except ImportError:
            raise LeaderError(self.port, "hidapi is not installed (pip install 'vitac-tracing[teleop]')") from None
        path = self.config.path.encode() if self.config.path else self._find(enumerate_fn)
        self.port = path.decode(errors="replace")
        device = factory()
        try:
            device.open_path(path)
        except (OSError, ValueError) as exc:
            raise LeaderError(self.port, f"cannot open the HID device ({exc}; permissions: a udev rule for "
                                         f"/dev/hidraw*, docs/teleop-hardware.md)") from None
        self._device, self._last_axes = device, self.clock()

    def _find(self, enumerate_fn: Callable[[], list[dict[str, Any]]]) -> bytes:
        for info in enumerate_fn():
            vid, pid = info.get("vendor_id"), info.get("product_id")
            if vid == 0x256F or (vid, pid) in KNOWN_DEVICES:
                path = info["path"]
                return path if isinstance(path, bytes) else str(path).encode()
        raise LeaderError(self.port, "no 3Dconnexion device found (hid.enumerate); is it plugged in?")

    def read(self) -> LeaderState:
        if self._device is None:
            raise LeaderError(self.port, "not connected (call connect() first)")
        for _ in range(READS_PER_CALL):
            try:
                report = self._device.read(64, 0)
            except (OSError, ValueError) as exc:
                raise LeaderError(self.port, f"read failed ({exc}); unplugged?") from None
            if not report:
                break
            self._take(parse_report(report))
        now = self.clock()
        deadman = bool(self._buttons >> self.config.deadman_button & 1)
        stale = self.config.axis_timeout_s is not None and now - self._last_axes > self.config.axis_timeout_s
        twist = np.zeros(6)
        if deadman and not stale:
            twist[:3] = np.asarray(self.config.max_linear_mps) * (self._m_lin @ self._shape(self._t))
            twist[3:] = np.asarray(self.config.max_angular_radps) * (self._m_rot @ self._shape(self._r))
        raw = np.concatenate([self._t, self._r, [float(self._buttons)]])
        return LeaderState(timestamp=now, joints=None, grippers=self.grippers.copy(), deadman=deadman,
                           raw=raw, twist=twist, arm=self.arm)

    def _shape(self, axes: np.ndarray) -> np.ndarray:
        a = np.clip(axes / self.config.full_scale, -1.0, 1.0)
        d = self.config.deadzone
        return np.where(np.abs(a) > d, np.sign(a) * (np.abs(a) - d) / (1.0 - d), 0.0)

    def _take(self, parsed: dict[str, Any]) -> None:
        if "t" in parsed or "r" in parsed:
            self._t = parsed.get("t", self._t)
            self._r = parsed.get("r", self._r)
            self._last_axes = self.clock()
        if "buttons" in parsed:
            before, self._buttons = self._buttons, parsed["buttons"]
            bit = 1 << self.config.toggle_button
            if self._buttons & bit and not before & bit:
                self._press_at = self.clock()
            elif before & bit and not self._buttons & bit and self._press_at is not None:
                held = self.clock() - self._press_at
                self._press_at = None
                side = 0 if self.arm == "left" else 1
                if held < self.config.long_press_s:
                    self.grippers[side] = 0.0 if self.grippers[side] > 0 else GRIPPER_OPEN_M
                elif not self._buttons >> self.config.deadman_button & 1:
                    self.arm = "right" if self.arm == "left" else "left"

    def disconnect(self) -> None:
        if self._device is not None:
            self._device.close()
            self._device = None
