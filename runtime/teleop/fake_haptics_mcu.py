"""A fake haptics microcontroller on a pseudo-terminal: ``deploy/haptics/vitac_haptics.ino`` in Python.

The same parser (resync on ``0xA5``, CRC-8 check), acknowledgement and off-when-silent timeout
(:data:`~vitac.runtime.teleop.serial_haptics.DEVICE_TIMEOUT_S`) as the sketch, so
:class:`~vitac.runtime.teleop.serial_haptics.SerialHaptics` can be tested byte for byte
without hardware. :meth:`FakeHapticsMcu.duty` renders the patterns as the sketch's PWM does.
"""
from __future__ import annotations

import os
import select
import threading
import time

from vitac.runtime.teleop.pty_device import PtyDevice
from vitac.runtime.teleop.serial_haptics import (
    ACK_START, COMMAND_SIZE, COMMAND_START, DEVICE_TIMEOUT_S, crc8)

__all__ = ["FakeHapticsMcu", "pattern_on"]


def pattern_on(pattern: int, t_ms: int) -> bool:
    """Whether a pattern's motor is on at ``t_ms`` [ms] (the sketch's ``patternOn``)."""
    if pattern == 1:
        return True
    if pattern == 2:
        return t_ms % 300 < 150
    if pattern == 3:
        phase = t_ms % 600
        return phase < 80 or 160 <= phase < 240
    return False


class FakeHapticsMcu(PtyDevice):
    """The sketch on a pty (module docstring).

    Args:
        ack: answer commands (False: a board without the sketch, or a wrong baud).

    Attributes:
        path: the slave end to give :class:`SerialHaptics`.
        commands: every valid 7-byte command received, as bytes.
        rejected: bytes dropped by the parser (bad checksum, garbage).
        intensity / pattern: per arm ``[left, right]`` as last commanded (0 after a timeout).
        timed_out: set when the timeout switched the motors off; timeout_at: when [monotonic s].
    """

    def __init__(self, ack: bool = True):
        self.ack = ack
        self.commands: list[bytes] = []
        self.rejected = 0
        self.intensity, self.pattern = [0, 0], [0, 0]
        self.timed_out = threading.Event()
        self.timeout_at = 0.0
        self.last_valid = 0.0
        self._timeout_flag = False
        self._lock = threading.Lock()
        self._received = threading.Condition(self._lock)
        self._start_pty("fake-haptics-mcu", self._run)

    def wait_commands(self, count: int, timeout_s: float = 2.0) -> bool:
        """Wait until ``count`` valid commands arrived in all; False on timeout [s]."""
        with self._received:
            return self._received.wait_for(lambda: len(self.commands) >= count, timeout_s)

    def motors_on(self) -> tuple[bool, bool]:
        with self._lock:
            return tuple(i > 0 and p > 0 for i, p in zip(self.intensity, self.pattern))  # type: ignore[return-value]

    def duty(self, arm: int, t_ms: int) -> int:
        """PWM duty (0-255) of motor ``arm`` (0 left, 1 right) at ``t_ms`` [ms]."""
        with self._lock:
            return self.intensity[arm] if pattern_on(self.pattern[arm], t_ms) else 0

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.005)
            if ready:
                try:
                    buf += os.read(self._master, 256)
                except OSError:
                    return
                self._parse(buf)
            with self._lock:
                on = any(i and p for i, p in zip(self.intensity, self.pattern))
                if on and time.monotonic() - self.last_valid > DEVICE_TIMEOUT_S:
                    self.intensity, self.pattern = [0, 0], [0, 0]
                    self._timeout_flag = True
                    self.timeout_at = time.monotonic()
                    self.timed_out.set()

    def _parse(self, buf: bytearray) -> None:
        while buf:
            if buf[0] != COMMAND_START:
                del buf[0]
                self.rejected += 1
                continue
            if len(buf) < COMMAND_SIZE:
                return
            packet = bytes(buf[:COMMAND_SIZE])
            if crc8(packet[:-1]) != packet[-1]:
                del buf[0]
                self.rejected += 1
                continue
            del buf[:COMMAND_SIZE]
            with self._lock:
                self.commands.append(packet)
                self.intensity = [packet[2], packet[4]]
                self.pattern = [p if p <= 3 else 0 for p in (packet[3], packet[5])]   # unknown: off
                self.last_valid = time.monotonic()
                flags = (int(packet[2] > 0 and packet[3] > 0) | int(packet[4] > 0 and packet[5] > 0) << 1
                         | int(self._timeout_flag) << 2)
                self._timeout_flag = False
                self._received.notify_all()
            if self.ack:
                ack = bytes([ACK_START, packet[1], flags])
                os.write(self._master, ack + bytes([crc8(ack)]))
