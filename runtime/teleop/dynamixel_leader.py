"""The Dynamixel replica leader: the paper's 3D-printed YuMi replica (section IV-A, Fig. 3), GELLO-style.

Each replica arm has seven X-series servos (torque off: the operator moves them) in vitac's
joint order (YuMi axes 1, 2, 7, 3, 4, 5, 6) and one *trigger* servo for the gripper. The
leader reads them with ``dynamixel-sdk`` (Protocol 2.0): per tick one ``GroupSyncRead`` of
present velocity and position (addresses 128 and 132, 8 bytes per servo) per bus; one bus per
arm (two U2D2 / FTDI adapters) or both arms on one bus (same ``port``). Both buses' sync
reads are sent first and their answers collected after, so the two reads overlap.

Bus settings and why (wire time of one sync read, 8N1 = 10 bits a byte):

    bytes = (14 + n) + n * (11 + 8)          # instruction + n status packets
    t_read = 10 * bytes / baud + n * t_return_delay + t_usb_latency

For one arm (n = 8 servos) that is 174 bytes:

- at the servos' factory 57600 baud: 30.2 ms on the wire, plus 8 x 0.5 ms factory return delay
  (register 9 = 250 x 2 us) and up to 16 ms FTDI latency timer: ~50 ms, too slow for the
  paper's 30 Hz (33 ms a tick);
- at the default :attr:`DynamixelLeaderConfig.baud_rate` 1 Mbit/s: 1.74 ms on the wire, 0 return
  delay (the leader writes register 9 = 0 at connect when it differs; torque is off, so the
  EEPROM write is allowed), 1 ms latency timer: ~2.7 ms per arm, ~5 ms a tick for both arms
  (both arms on one bus, n = 16: 334 bytes, ~4.3 ms). 1 Mbit/s rather than the X-series' 2-4
  Mbit/s: plenty of margin and tolerant of long, unshielded replica cables.
  The servos' own baud register (8) must be set to match once, with Dynamixel Wizard.

The FTDI latency timer (``/sys/bus/usb-serial/devices/ttyUSB*/latency_timer``, default 16 ms)
batches USB transfers; set it to 1 ms (docs/teleop-hardware.md has the udev rule). The leader
warns at connect when it reads a larger value, and sizes its status timeout from
:attr:`DynamixelLeaderConfig.latency_timer_ms` (the SDK's own assumes 16 ms).

Angles: ``raw = (ticks - 2048) * 2 pi / 4096`` [rad] with ``ticks`` the signed 32-bit present
position (multi-turn and negative values are real), then the follower angle
``q = sign * raw + offset`` (:class:`~vitac.runtime.teleop.leader.JointCalibration`). The
trigger maps linearly from its ``closed`` to ``open`` raw angle onto the gripper opening
``[0, 0.025]`` m, clipped.

Faults: a servo that does not answer PING at connect, or a sync read that fails
``1 + retries`` times in a row, raises :class:`LeaderError` naming the port, the servo ids that
no longer answer PING and the SDK's reason. One failed read is retried at once (a lost status
packet, noise on the bus: cost < 5 ms at the defaults); a second failure in a row is a fault,
never a stale value.
"""
from __future__ import annotations

import logging
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, field_validator, model_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import ConfigError, InputError, describe_array
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS
from vitac.runtime.teleop.haptics import HapticDevice
from vitac.runtime.teleop.leader import Feedback, JointCalibration, Leader, LeaderError, LeaderState

__all__ = ["DynamixelArmConfig", "DynamixelLeaderConfig", "DynamixelLeader", "ticks_to_rad",
           "sync_read_time_s", "GRIPPER_MAX_OPENING_M"]

log = logging.getLogger(__name__)

try:
    from termios import error as _TermiosError    # pyserial's flush on a vanished tty raises this, not OSError
except ImportError:                               # not POSIX
    _TermiosError = OSError
#: what a serial port that disappeared raises through dynamixel-sdk
SERIAL_ERRORS: tuple[type[BaseException], ...] = (OSError, _TermiosError)

GRIPPER_MAX_OPENING_M = 0.025
TICKS_PER_REV = 4096
CENTER_TICKS = 2048
VELOCITY_UNIT_RADPS = 0.229 * 2.0 * math.pi / 60.0
ADDR_RETURN_DELAY_TIME, ADDR_TORQUE_ENABLE = 9, 64
ADDR_PRESENT_VELOCITY, READ_LENGTH = 128, 8            # velocity (4) then position (4)
SDK_BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
                  1152000, 2000000, 2500000, 3000000, 3500000, 4000000)


def ticks_to_rad(ticks: Any) -> np.ndarray:
    """X-series raw angle [rad] of a present position [ticks] (signed): ``(ticks - 2048) * 2 pi / 4096``."""
    return (np.asarray(ticks, dtype=np.int64) - CENTER_TICKS) * (2.0 * math.pi / TICKS_PER_REV)


def _signed32(value: int) -> int:
    return value - (1 << 32) if value >= 1 << 31 else value


def sync_read_time_s(n_servos: int, baud: int, return_delay_us: float = 0.0, latency_ms: float = 1.0,
                     data_bytes: int = READ_LENGTH) -> float:
    """Expected duration [s] of one sync read of ``n_servos`` (module docstring formula)."""
    n_bytes = (14 + n_servos) + n_servos * (11 + data_bytes)
    return 10.0 * n_bytes / baud + n_servos * return_delay_us * 1e-6 + latency_ms * 1e-3


class DynamixelArmConfig(ConfigModel):
    """One replica arm.

    Attributes:
        port: its bus (``/dev/serial/by-id/usb-FTDI_...``); both arms may name the same one.
        joint_ids: the 7 servo ids in vitac's joint order (YuMi axes 1, 2, 7, 3, 4, 5, 6).
        joint_signs: +1 / -1 per joint (the servo turns with / against the YuMi joint).
        trigger_id: the gripper trigger's servo id.
        trigger_open_rad / trigger_closed_rad: the trigger's raw angle [rad] with the gripper
            fully open (0.025 m) / closed (0 m).
    """

    port: str = Field(min_length=1)
    joint_ids: list[int] = Field(min_length=7, max_length=7)
    joint_signs: list[int] = Field(default_factory=lambda: [1] * 7, min_length=7, max_length=7)
    trigger_id: int = Field(ge=0, le=252)
    trigger_open_rad: float = 0.0
    trigger_closed_rad: float = -0.8

    @field_validator("joint_ids")
    @classmethod
    def _ids(cls, v: list[int]) -> list[int]:
        if any(not 0 <= i <= 252 for i in v):
            raise ValueError("servo ids are in 0..252")
        return v

    @field_validator("joint_signs")
    @classmethod
    def _signs(cls, v: list[int]) -> list[int]:
        if any(s not in (-1, 1) for s in v):
            raise ValueError("each sign is +1 or -1")
        return v

    @model_validator(mode="after")
    def _trigger(self) -> "DynamixelArmConfig":
        if not math.isclose(self.trigger_open_rad, self.trigger_closed_rad) and math.isfinite(
                self.trigger_open_rad - self.trigger_closed_rad):
            return self
        raise ValueError("trigger_open_rad and trigger_closed_rad must differ (finite)")


class DynamixelLeaderConfig(ConfigModel):
    """The replica's buses (module docstring for why these defaults).

    Attributes:
        left / right: the arms.
        baud_rate: bus speed [bit/s] (the servos' register 8 must match).
        return_delay_time_us: written to each servo's register 9 at connect when it differs [us], even, <= 508.
        latency_timer_ms: the USB adapter's latency timer [ms] (FTDI: set to 1).
        packet_timeout_margin_ms: added to a status packet's wire and latency time before it
            counts as lost [ms].
        retries: immediate re-reads of a failed sync read before it is a fault.
        calibration_file: JSON of the calibration (:class:`JointCalibration`), loaded at
            connect when it exists, written by :meth:`DynamixelLeader.calibrate`.
    """

    left: DynamixelArmConfig
    right: DynamixelArmConfig
    baud_rate: int = 1_000_000
    return_delay_time_us: int = Field(default=0, ge=0, le=508, multiple_of=2)
    latency_timer_ms: float = Field(default=1.0, gt=0, le=255)
    packet_timeout_margin_ms: float = Field(default=2.0, ge=0, le=1000)
    retries: int = Field(default=1, ge=0, le=5)
    calibration_file: str | None = None

    @field_validator("baud_rate")
    @classmethod
    def _baud(cls, v: int) -> int:
        if v not in SDK_BAUD_RATES:
            raise ValueError(f"one of the rates dynamixel-sdk opens: {SDK_BAUD_RATES}")
        return v

    @model_validator(mode="after")
    def _unique_ids_per_bus(self) -> "DynamixelLeaderConfig":
        seen: dict[tuple[str, int], str] = {}
        for arm in ARMS:
            cfg: DynamixelArmConfig = getattr(self, arm)
            for name, sid in [*zip(ARM_JOINT_NAMES[:7], cfg.joint_ids), ("trigger", cfg.trigger_id)]:
                key = (cfg.port, sid)
                if key in seen:
                    raise ValueError(f"servo id {sid} is used twice on {cfg.port} ({seen[key]} and {arm} {name})")
                seen[key] = f"{arm} {name}"
        return self


def _port_handler(port: str, latency_ms: float, margin_ms: float) -> Any:
    """A dynamixel-sdk PortHandler whose status timeout uses our latency timer, not the SDK's fixed 16 ms."""
    from dynamixel_sdk import PortHandler

    class _Port(PortHandler):
        def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 (SDK name)
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * latency_ms + margin_ms

    return _Port(port)


class _Bus:
    """One serial bus: its servo ids (in read order) and one GroupSyncRead of velocity + position."""

    def __init__(self, port: str, ids: list[int], names: dict[int, str]):
        self.port, self.ids, self.names = port, ids, names
        self.handler: Any = None
        self.packets: Any = None
        self.sync: Any = None

    def open(self, cfg: DynamixelLeaderConfig) -> None:
        try:
            from dynamixel_sdk import GroupSyncRead, PacketHandler
        except ImportError:
            raise LeaderError(self.port, "dynamixel-sdk is not installed (pip install 'vitac-tracing[teleop]')") from None
        self.handler = _port_handler(self.port, cfg.latency_timer_ms, cfg.packet_timeout_margin_ms)
        try:
            ok = self.handler.openPort() and self.handler.setBaudRate(cfg.baud_rate)
        except (*SERIAL_ERRORS, ValueError) as exc:
            raise LeaderError(self.port, f"cannot open the serial port ({exc})") from None
        if not ok:
            raise LeaderError(self.port, f"cannot open the serial port at {cfg.baud_rate} baud")
        _check_latency_timer(self.port, cfg.latency_timer_ms)
        self.packets = PacketHandler(2.0)
        missing = self.unanswered()
        if missing:
            raise LeaderError(self.port, "; ".join(missing))
        for sid in self.ids:
            self._set_return_delay(sid, cfg.return_delay_time_us // 2)
        self.sync = GroupSyncRead(self.handler, self.packets, ADDR_PRESENT_VELOCITY, READ_LENGTH)
        for sid in self.ids:
            self.sync.addParam(sid)

    def unanswered(self) -> list[str]:
        """``servo id N (name) does not answer PING: reason`` for each silent servo."""
        out = []
        for sid in self.ids:
            _, result, _ = self._io(self.packets.ping, self.handler, sid)
            if result != 0:
                out.append(f"servo id {sid} ({self.names[sid]}) does not answer PING: "
                           f"{self.packets.getTxRxResult(result)}")
        return out

    def _set_return_delay(self, sid: int, value: int) -> None:
        current, result, error = self._io(self.packets.read1ByteTxRx, self.handler, sid, ADDR_RETURN_DELAY_TIME)
        if result == 0 and error == 0 and current == value:
            return
        for address, data in ((ADDR_TORQUE_ENABLE, 0), (ADDR_RETURN_DELAY_TIME, value)):
            result, error = self._io(self.packets.write1ByteTxRx, self.handler, sid, address, data)
            if result != 0 or error != 0:
                why = self.packets.getTxRxResult(result) if result != 0 else self.packets.getRxPacketError(error)
                raise LeaderError(self.port, f"servo id {sid} ({self.names[sid]}): writing register {address} "
                                             f"= {data} failed: {why}")

    def send(self) -> int:
        return self._io(self.sync.txPacket)

    def receive(self) -> int:
        return self._io(self.sync.rxPacket)

    def _io(self, call: Any, *args: Any) -> Any:
        """``call(*args)`` with the serial port's OS errors (an unplugged adapter) as LeaderError."""
        try:
            return call(*args)
        except SERIAL_ERRORS as exc:
            raise LeaderError(self.port, f"serial port failed ({exc}); adapter unplugged?") from None

    def values(self) -> tuple[np.ndarray, np.ndarray]:
        """(ticks, velocity ticks) per id, signed."""
        pos = [_signed32(self.sync.getData(sid, ADDR_PRESENT_VELOCITY + 4, 4)) for sid in self.ids]
        vel = [_signed32(self.sync.getData(sid, ADDR_PRESENT_VELOCITY, 4)) for sid in self.ids]
        return np.asarray(pos, np.int64), np.asarray(vel, np.int64)

    def close(self) -> None:
        if self.handler is not None and self.handler.is_open:
            try:
                self.handler.closePort()
            except SERIAL_ERRORS:
                pass                              # an unplugged adapter: nothing left to release


def _check_latency_timer(port: str, latency_ms: float) -> None:
    sysfs = Path("/sys/bus/usb-serial/devices") / os.path.basename(os.path.realpath(port)) / "latency_timer"
    try:
        value = int(sysfs.read_text().strip())
    except (OSError, ValueError):
        return
    if value > latency_ms:
        log.warning("%s: USB latency timer is %d ms (configured %g ms): each read waits up to that long; "
                    "echo 1 | sudo tee %s (docs/teleop-hardware.md)", port, value, latency_ms, sysfs)


class DynamixelLeader(Leader):
    """The replica (module docstring). Use: :meth:`connect`; :meth:`calibrate` (or a
    ``calibration_file``); :meth:`rewrap` against the follower's joints; :meth:`read` each tick.

    Args:
        config: the buses and servos.
        haptics: vibration motors driven by :meth:`send_feedback` (optional).

    Attributes:
        calibration: the joint mapping (None until calibrated or loaded).
        velocity_radps: (14,) follower-frame joint velocities of the last read [rad/s].
        read_s: duration of the last read [s]; retried_reads: reads that needed a retry.
    """

    name, kind = "dynamixel", "joint"

    def __init__(self, config: DynamixelLeaderConfig, haptics: HapticDevice | None = None):
        self.config, self.haptics = config, haptics
        self.port = ",".join(dict.fromkeys((config.left.port, config.right.port)))
        self.calibration: JointCalibration | None = None
        self.velocity_radps = np.zeros(14)
        self.read_s, self.retried_reads = 0.0, 0
        self._signs = np.asarray(config.left.joint_signs + config.right.joint_signs, float)
        self._buses: list[_Bus] = []
        self._slots: list[tuple[int, int]] = []   # (bus index, index in bus) per servo, joints (14) then triggers (2)

    def connect(self) -> None:
        buses: dict[str, _Bus] = {}
        slots = []
        servos = [(arm, i, name) for arm in ARMS for i, name in enumerate(ARM_JOINT_NAMES[7 * ARMS.index(arm):][:7])]
        servos += [(arm, 7, f"{arm} trigger") for arm in ARMS]
        for arm, i, name in servos:
            cfg: DynamixelArmConfig = getattr(self.config, arm)
            sid = cfg.joint_ids[i] if i < 7 else cfg.trigger_id
            bus = buses.setdefault(cfg.port, _Bus(cfg.port, [], {}))
            bus.ids.append(sid)
            bus.names[sid] = name
            slots.append((list(buses).index(cfg.port), len(bus.ids) - 1))
        self._buses, self._slots = list(buses.values()), slots
        try:
            for bus in self._buses:
                bus.open(self.config)
            path = self.config.calibration_file
            if self.calibration is None and path and Path(path).exists():
                self.load_calibration(path)
            if self.haptics is not None:
                self.haptics.connect()
        except (LeaderError, ConfigError):
            self.disconnect()
            raise

    def read_raw(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(timestamp [s], raw angles (16,) [rad]: 14 joints then 2 triggers, raw velocities (16,) [rad/s]).

        The timestamp is ``time.monotonic()`` just after the instructions went out (when the
        servos sample). Raises :class:`LeaderError` (module docstring "Faults")."""
        if not self._buses or self._buses[0].sync is None:
            raise LeaderError(self.port, "not connected (call connect() first)")
        start = time.perf_counter()
        pending = list(range(len(self._buses)))
        for attempt in range(self.config.retries + 1):
            results = {b: self._buses[b].send() for b in pending}
            stamp = time.monotonic()
            results = {b: (results[b] if results[b] != 0 else self._buses[b].receive()) for b in pending}
            pending = [b for b, r in results.items() if r != 0]
            if not pending:
                break
            self.retried_reads += attempt < self.config.retries
        else:
            bus = self._buses[pending[0]]
            why = bus.packets.getTxRxResult(results[pending[0]])
            missing = bus.unanswered()
            raise LeaderError(bus.port, f"sync read of present position failed {self.config.retries + 1} times "
                                        f"in a row ({why}); " + ("; ".join(missing) or "every servo answers PING"))
        values = [bus.values() for bus in self._buses]
        ticks = np.array([values[b][0][i] for b, i in self._slots])
        vel = np.array([values[b][1][i] for b, i in self._slots], float) * VELOCITY_UNIT_RADPS
        self.read_s = time.perf_counter() - start
        return stamp, ticks_to_rad(ticks), vel

    def read(self) -> LeaderState:
        stamp, raw, vel = self.read_raw()
        if self.calibration is None:
            raise LeaderError(self.port, "not calibrated: call calibrate(follower_q) or set calibration_file")
        self.velocity_radps = self._signs * vel[:14]
        return LeaderState(timestamp=stamp, joints=self.calibration.apply(raw[:14]),
                           grippers=self.gripper_openings(raw[14:]), deadman=True, raw=raw)

    def gripper_openings(self, trigger_raw: np.ndarray) -> np.ndarray:
        """(2,) openings [m] of the (left, right) triggers' raw angles [rad] (wrapped to the
        turn nearest the configured range, then linear from closed to open, clipped)."""
        out = []
        for arm, raw in zip(ARMS, trigger_raw):
            cfg: DynamixelArmConfig = getattr(self.config, arm)
            mid = 0.5 * (cfg.trigger_open_rad + cfg.trigger_closed_rad)
            raw = mid + (raw - mid + math.pi) % (2 * math.pi) - math.pi
            fraction = (raw - cfg.trigger_closed_rad) / (cfg.trigger_open_rad - cfg.trigger_closed_rad)
            out.append(GRIPPER_MAX_OPENING_M * min(1.0, max(0.0, fraction)))
        return np.asarray(out)

    def calibrate(self, follower_q: np.ndarray) -> None:
        """Leader held in the follower's pose ``follower_q`` (14,) [rad]: ``offset = q - sign * raw``
        (signs from the config); saved to ``calibration_file`` when one is set."""
        q = _joints("follower_q", follower_q)
        _, raw, _ = self.read_raw()
        self.calibration = JointCalibration.from_pose(raw[:14], q, self._signs)
        if self.config.calibration_file:
            self.save_calibration(self.config.calibration_file)

    def rewrap(self, reference_q: np.ndarray) -> None:
        """Shift each calibrated joint by ``2 pi k`` to within pi of ``reference_q`` (14,) [rad]
        (the follower's measured joints at start; a servo may power up a turn away)."""
        if self.calibration is None:
            raise LeaderError(self.port, "not calibrated: call calibrate(follower_q) or set calibration_file")
        _, raw, _ = self.read_raw()
        self.calibration = self.calibration.rewrap(raw[:14], _joints("reference_q", reference_q))

    def align(self, follower_q: np.ndarray) -> None:
        """The engage check's first step: the 2 pi re-wrap against the follower's joints (:meth:`rewrap`)."""
        self.rewrap(follower_q)

    def save_calibration(self, path: str | Path) -> None:
        if self.calibration is None:
            raise LeaderError(self.port, "not calibrated: nothing to save")
        self.calibration.save(path)

    def load_calibration(self, path: str | Path) -> None:
        """Load a calibration; its signs must be the config's (a changed sign means recalibrate)."""
        cal = JointCalibration.load(path)
        if cal.sign.shape != (14,) or not np.array_equal(cal.sign, self._signs):
            raise ConfigError("calibration_file", str(path),
                              f"a calibration of 14 joints with the configured signs {self._signs.astype(int).tolist()}"
                              f" (recalibrate after changing joint_signs); it has {cal.sign.astype(int).tolist()}", path)
        self.calibration = cal

    def send_feedback(self, feedback: Feedback) -> None:
        if self.haptics is not None:
            self.haptics.send(feedback)

    def disconnect(self) -> None:
        if self.haptics is not None:
            self.haptics.close()                  # motors off first (HapticDevice.close)
        for bus in self._buses:
            bus.close()


def _joints(name: str, q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (14,) or not np.all(np.isfinite(q)):
        raise InputError(name, "finite (14,) joint angles [rad]", describe_array(q))
    return q
