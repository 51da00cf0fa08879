"""Serial haptics: a microcontroller driving the leader grippers' vibration motors (paper IV-A, eq. 1).

The host sends one 7-byte command per call of :meth:`SerialHaptics.send` (the teleoperation
loop calls it every tick, 30 Hz; at least every :data:`KEEPALIVE_S` = 0.1 s, i.e. >= 10 Hz):

    byte 0  0xA5                 start
    byte 1  seq                  u8, +1 per packet (wraps)
    byte 2  left_intensity       u8, round(255 * intensity)
    byte 3  left_pattern         u8, index in FEEDBACK_PATTERNS: 0 off, 1 steady, 2 pulse, 3 double
    byte 4  right_intensity      u8
    byte 5  right_pattern        u8
    byte 6  crc8                 CRC-8 (poly 0x07, init 0x00, MSB first; CRC-8/SMBUS) of bytes 0-5

The device (``deploy/haptics/vitac_haptics.ino``) answers each valid command with a 4-byte
acknowledgement ``0x5A, seq, flags, crc8(bytes 0-2)`` (flags bit 0: left motor on, bit 1:
right motor on, bit 2: a timeout switched the motors off since the last command). It switches
both motors off when no valid command arrived for :data:`DEVICE_TIMEOUT_S` = 0.25 s, so a
crashed or hung host never leaves a motor running; the host raises :class:`LeaderError` when no
acknowledgement came for ``ack_timeout_s``. Patterns (device side): ``steady`` PWM duty =
intensity; ``pulse`` 150 ms on / 150 ms off; ``double`` on 80, off 80, on 80, off 360 ms.

Serial: 115200 baud 8N1 (a packet takes 0.6 ms). Opening the port resets an Arduino (DTR);
:meth:`SerialHaptics.connect` repeats an all-off command until the first acknowledgement
(``connect_timeout_s`` covers the ~1.6 s bootloader).
"""
from __future__ import annotations

import time
from typing import Any

from pydantic import Field

from vitac.runtime.config import ConfigModel
from vitac.runtime.teleop.haptics import HapticDevice
from vitac.runtime.teleop.leader import FEEDBACK_PATTERNS, Feedback, LeaderError

__all__ = ["SerialHapticsConfig", "SerialHaptics", "crc8", "encode_command", "decode_ack",
           "COMMAND_START", "ACK_START", "COMMAND_SIZE", "ACK_SIZE", "KEEPALIVE_S", "DEVICE_TIMEOUT_S"]

COMMAND_START, ACK_START = 0xA5, 0x5A
COMMAND_SIZE, ACK_SIZE = 7, 4
KEEPALIVE_S = 0.1
DEVICE_TIMEOUT_S = 0.25

try:
    from termios import error as _TermiosError    # pyserial's flush on a vanished tty raises this, not OSError
except ImportError:                               # not POSIX
    _TermiosError = OSError
_SERIAL_ERRORS: tuple[type[BaseException], ...] = (OSError, _TermiosError)


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS: polynomial 0x07, initial value 0, MSB first, no final xor (``crc8(b"123456789") == 0xF4``)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def encode_command(seq: int, feedback: Feedback) -> bytes:
    """The 7-byte command of ``feedback`` (module docstring); a pattern ``off`` sends intensity 0."""
    body = bytearray([COMMAND_START, seq & 0xFF])
    for arm in ("left", "right"):
        pattern = FEEDBACK_PATTERNS.index(feedback.pattern[arm])
        body += bytes([0 if pattern == 0 else round(255 * feedback.intensity[arm]), pattern])
    return bytes(body + bytes([crc8(bytes(body))]))


def decode_ack(packet: bytes) -> tuple[int, int] | None:
    """``(seq, flags)`` of a valid 4-byte acknowledgement, else None."""
    if len(packet) != ACK_SIZE or packet[0] != ACK_START or crc8(packet[:3]) != packet[3]:
        return None
    return packet[1], packet[2]


class SerialHapticsConfig(ConfigModel):
    """Attributes:
        port: the microcontroller's serial port (``/dev/serial/by-id/usb-Arduino...``).
        baud_rate: [bit/s], as the sketch.
        connect_timeout_s: wait for the first acknowledgement [s] (covers the Arduino's reset).
        ack_timeout_s: no acknowledgement for this long while sending is a fault [s].
    """

    port: str = Field(min_length=1)
    baud_rate: int = Field(default=115200, gt=0)
    connect_timeout_s: float = Field(default=3.0, gt=0, le=30)
    ack_timeout_s: float = Field(default=0.5, gt=0, le=10)


class SerialHaptics(HapticDevice):
    """The microcontroller backend (module docstring).

    Attributes:
        acked: acknowledgements received; flags: the last acknowledgement's flags.
        device_timeouts: acknowledgements saying the device's timeout had switched the motors
            off (the host sent too late: a stalled loop).
        keepalive_s: call :meth:`send` at least this often [s].
    """

    keepalive_s = KEEPALIVE_S

    def __init__(self, config: SerialHapticsConfig):
        self.config, self.port = config, config.port
        self.sent, self.acked, self.flags, self.device_timeouts = 0, 0, 0, 0
        self._serial: Any = None
        self._rx = bytearray()
        self._last_ack = 0.0

    def connect(self) -> None:
        try:
            import serial
        except ImportError:
            raise LeaderError(self.port, "pyserial is not installed (pip install 'vitac-tracing[teleop]')") from None
        try:
            self._serial = serial.Serial(self.port, self.config.baud_rate, timeout=0, write_timeout=0.1)
        except (*_SERIAL_ERRORS, ValueError) as exc:
            raise LeaderError(self.port, f"cannot open the serial port ({exc})") from None
        deadline = time.monotonic() + self.config.connect_timeout_s
        while time.monotonic() < deadline:
            before = self.acked
            self._write(encode_command(self.sent, Feedback.off()))
            retry_at = time.monotonic() + 0.1
            while time.monotonic() < retry_at and self.acked == before:
                self._poll(wait_s=0.01)
            if self.acked > before:
                return
        self.close()
        raise LeaderError(self.port, f"no acknowledgement within {self.config.connect_timeout_s:g} s "
                                     f"(is deploy/haptics/vitac_haptics.ino flashed, at {self.config.baud_rate} baud?)")

    def send(self, feedback: Feedback) -> None:
        """Write the command now; raises :class:`LeaderError` when the port fails or the device
        stopped acknowledging (``ack_timeout_s``)."""
        if self._serial is None:
            raise LeaderError(self.port, "not connected (call connect() first)")
        self._write(encode_command(self.sent, feedback))
        self._poll(wait_s=0.0)
        silent_s = time.monotonic() - self._last_ack
        if silent_s > self.config.ack_timeout_s:
            raise LeaderError(self.port, f"the haptics device stopped acknowledging ({silent_s:.2f} s without an "
                                         f"acknowledgement; limit {self.config.ack_timeout_s:g} s)")

    def close(self) -> None:
        if self._serial is None:
            return
        try:
            self._serial.write(encode_command(self.sent, Feedback.off()))
            self._serial.flush()
            self.sent += 1
        except _SERIAL_ERRORS:
            pass                                  # the device times out by itself (DEVICE_TIMEOUT_S)
        self._serial.close()
        self._serial = None

    def _write(self, packet: bytes) -> None:
        try:
            self._serial.write(packet)
        except _SERIAL_ERRORS as exc:
            raise LeaderError(self.port, f"write failed ({exc})") from None
        self.sent += 1

    def _poll(self, wait_s: float) -> None:
        """Read what arrived (waiting up to ``wait_s`` [s] for a byte) and take the acknowledgements."""
        try:
            self._serial.timeout = wait_s
            chunk = self._serial.read(max(1, self._serial.in_waiting))
        except _SERIAL_ERRORS as exc:
            raise LeaderError(self.port, f"read failed ({exc})") from None
        self._rx += chunk
        while len(self._rx) >= ACK_SIZE:
            start = self._rx.find(bytes([ACK_START]))
            if start < 0:
                self._rx.clear()
                break
            del self._rx[:start]
            if len(self._rx) < ACK_SIZE:
                break
            ack = decode_ack(bytes(self._rx[:ACK_SIZE]))
            if ack is None:
                del self._rx[:1]
                continue
            del self._rx[:ACK_SIZE]
            self.acked, self.flags, self._last_ack = self.acked + 1, ack[1], time.monotonic()
            self.device_timeouts += bool(ack[1] & 4)
