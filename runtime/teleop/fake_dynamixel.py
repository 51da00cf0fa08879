"""A fake Dynamixel Protocol 2.0 bus on a pseudo-terminal: the hardware edge of the replica leader's tests.

The real ``dynamixel-sdk`` opens :attr:`FakeDynamixelBus.path` (the pty's slave end) as it
would open ``/dev/ttyUSB0``; a thread on the master end answers as X-series servos do
(e-manual "Protocol 2.0"): packets ``FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS | CRC_L CRC_H``
with ``LEN = len(INST + PARAMS + CRC)``, the CRC-16 of the Dynamixel protocol (polynomial
``0x8005``, initial value 0, no reflection) over the byte-stuffed packet, and byte stuffing
``FF FF FD -> FF FF FD FD`` in the instruction and parameters. Status packets have
instruction ``0x55`` and an error byte before the parameters.

Instructions: PING (0x01), READ (0x02), WRITE (0x03), SYNC_READ (0x82). Each servo has a
small stateful control table (X-series addresses: model number 0, ID 7, baud 8, return delay
time 9 [2 us], torque enable 64, status return level 68, present velocity 128 [0.229 rpm],
present position 132 [ticks, signed 32-bit]). Writes to read-only fields, or to the EEPROM
area (< 64) with torque on, answer the access error (7), as the servo does.

Faults for tests: :meth:`remove_servo` (it never answers), :meth:`drop_next_status` (the next
status packet is lost), :meth:`corrupt_next_status` (a bad CRC), negative positions via
:meth:`set_position_ticks`. With ``baud`` given, each packet is delayed by its wire time
``10 * bytes / baud`` [s] (8N1) and each status by the servo's return delay time, so read
timings mean what they would on a real bus.
"""
from __future__ import annotations

import os
import select
import struct
import threading
import time
from collections.abc import Iterable

from vitac.runtime.teleop.pty_device import PtyDevice

__all__ = ["FakeDynamixelBus", "dynamixel_crc16", "stuff", "unstuff", "build_packet",
           "ADDR_MODEL_NUMBER", "ADDR_RETURN_DELAY_TIME", "ADDR_TORQUE_ENABLE", "ADDR_PRESENT_VELOCITY",
           "ADDR_PRESENT_POSITION", "XL330_M288_MODEL"]

ADDR_MODEL_NUMBER = 0
ADDR_FIRMWARE_VERSION = 6
ADDR_ID = 7
ADDR_BAUD_RATE = 8
ADDR_RETURN_DELAY_TIME = 9
ADDR_OPERATING_MODE = 11
ADDR_TORQUE_ENABLE = 64
ADDR_STATUS_RETURN_LEVEL = 68
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
TABLE_SIZE = 147
#: the replica's servo (GELLO uses the XL330-M288-T; X-series model number)
XL330_M288_MODEL = 1200

INST_PING, INST_READ, INST_WRITE, INST_SYNC_READ, INST_STATUS = 0x01, 0x02, 0x03, 0x82, 0x55
BROADCAST_ID = 0xFE
ERR_CRC, ERR_INSTRUCTION, ERR_DATA_LENGTH, ERR_ACCESS = 0x03, 0x02, 0x05, 0x07
HEADER = b"\xff\xff\xfd\x00"
#: addresses a host may write (RAM above 64; EEPROM below it only with torque off)
_READ_ONLY = set(range(0, 7)) | set(range(122, TABLE_SIZE))


def dynamixel_crc16(data: bytes) -> int:
    """CRC-16 of Dynamixel Protocol 2.0 (CRC-16/BUYPASS: poly 0x8005, init 0, MSB first), bitwise."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in ``body`` (instruction + parameters)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the ``FD`` :func:`stuff` inserted."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


def build_packet(servo_id: int, body: bytes) -> bytes:
    """A whole Protocol 2.0 packet: header, id, length, stuffed ``body`` (instruction [+ error] + params), CRC."""
    stuffed = stuff(body)
    head = HEADER + bytes([servo_id]) + struct.pack("<H", len(stuffed) + 2)
    crc = dynamixel_crc16(head + stuffed)
    return head + stuffed + struct.pack("<H", crc)


class FakeDynamixelBus(PtyDevice):
    """X-series servos answering on a pseudo-terminal (module docstring).

    Args:
        servo_ids: the ids on the bus.
        model_number: what PING reports.
        baud: emulate the wire time at this baud rate [bit/s] (None: answer at once).
        return_delay_time: initial return delay time register [2 us units] (factory default 250).

    Attributes:
        path: the slave end to give ``PortHandler``.
        instructions: ``(instruction, id)`` of every valid instruction packet received.
    """

    def __init__(self, servo_ids: Iterable[int], model_number: int = XL330_M288_MODEL,
                 baud: int | None = None, return_delay_time: int = 250):
        self._lock = threading.Lock()
        self._tables: dict[int, bytearray] = {}
        for sid in servo_ids:
            table = bytearray(TABLE_SIZE)
            struct.pack_into("<H", table, ADDR_MODEL_NUMBER, model_number)
            table[ADDR_FIRMWARE_VERSION], table[ADDR_ID], table[ADDR_BAUD_RATE] = 52, sid, 3
            table[ADDR_RETURN_DELAY_TIME], table[ADDR_OPERATING_MODE] = return_delay_time, 3
            table[ADDR_STATUS_RETURN_LEVEL] = 2
            struct.pack_into("<i", table, ADDR_PRESENT_POSITION, 2048)
            self._tables[sid] = table
        self._removed: set[int] = set()
        self._drop, self._corrupt = 0, 0
        self.baud = baud
        self.instructions: list[tuple[int, int]] = []
        self._start_pty("fake-dynamixel", self._serve)

    # ---- test controls -------------------------------------------------------------------
    def set_position_ticks(self, servo_id: int, ticks: int) -> None:
        """Present position [ticks], signed 32-bit (multi-turn and negative values allowed)."""
        with self._lock:
            struct.pack_into("<i", self._tables[servo_id], ADDR_PRESENT_POSITION, int(ticks))

    def position_ticks(self, servo_id: int) -> int:
        """Present position [ticks], signed."""
        with self._lock:
            return struct.unpack_from("<i", self._tables[servo_id], ADDR_PRESENT_POSITION)[0]

    def set_velocity_ticks(self, servo_id: int, ticks: int) -> None:
        """Present velocity [0.229 rev/min], signed 32-bit."""
        with self._lock:
            struct.pack_into("<i", self._tables[servo_id], ADDR_PRESENT_VELOCITY, int(ticks))

    def register(self, servo_id: int, address: int, size: int = 1) -> int:
        """A control-table value (unsigned, little endian)."""
        with self._lock:
            return int.from_bytes(self._tables[servo_id][address:address + size], "little")

    def remove_servo(self, servo_id: int) -> None:
        """The servo stops answering (unplugged, wrong id, dead)."""
        with self._lock:
            self._removed.add(servo_id)

    def restore_servo(self, servo_id: int) -> None:
        with self._lock:
            self._removed.discard(servo_id)

    def drop_next_status(self, count: int = 1) -> None:
        """Lose the next ``count`` status packets (noise on the bus)."""
        with self._lock:
            self._drop += count

    def corrupt_next_status(self, count: int = 1) -> None:
        """Send the next ``count`` status packets with a wrong CRC."""
        with self._lock:
            self._corrupt += count

    # ---- the bus -------------------------------------------------------------------------
    def _serve(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.02)
            if not ready:
                continue
            try:
                buf += os.read(self._master, 4096)
            except OSError:
                return
            while True:
                packet = self._take_packet(buf)
                if packet is None:
                    break
                self._wire_delay(len(packet))
                self._handle(packet)

    @staticmethod
    def _take_packet(buf: bytearray) -> bytes | None:
        """Cut the first whole packet off ``buf`` (dropping leading garbage), or None."""
        start = buf.find(HEADER)
        if start < 0:
            del buf[:max(0, len(buf) - 3)]
            return None
        del buf[:start]
        if len(buf) < 7:
            return None
        total = 7 + struct.unpack_from("<H", buf, 5)[0]
        if len(buf) < total:
            return None
        packet = bytes(buf[:total])
        del buf[:total]
        return packet

    def _wire_delay(self, n_bytes: int, extra_s: float = 0.0) -> None:
        if self.baud:
            time.sleep(10.0 * n_bytes / self.baud + extra_s)

    def _handle(self, packet: bytes) -> None:
        sid, inst = packet[4], packet[7]
        crc_ok = dynamixel_crc16(packet[:-2]) == struct.unpack("<H", packet[-2:])[0]
        if not crc_ok:
            if sid != BROADCAST_ID:
                self._status(sid, ERR_CRC)
            return
        body = unstuff(packet[7:-2])
        params = body[1:]
        self.instructions.append((inst, sid))
        if inst == INST_PING:
            for target in (sorted(self._tables) if sid == BROADCAST_ID else [sid]):
                table = self._tables.get(target)
                if table is not None:
                    self._status(target, 0, bytes(table[0:2]) + bytes([table[ADDR_FIRMWARE_VERSION]]))
        elif inst == INST_READ and sid != BROADCAST_ID and sid in self._tables:
            if len(params) != 4:
                self._status(sid, ERR_DATA_LENGTH)
                return
            address, size = struct.unpack("<HH", params)
            self._reply_read(sid, address, size)
        elif inst == INST_WRITE and sid != BROADCAST_ID and sid in self._tables:
            self._write(sid, params)
        elif inst == INST_SYNC_READ and sid == BROADCAST_ID and len(params) >= 5:
            address, size = struct.unpack_from("<HH", params)
            for target in params[4:]:
                if target in self._tables:
                    self._reply_read(target, address, size)
        elif sid in self._tables:
            self._status(sid, ERR_INSTRUCTION)

    def _reply_read(self, sid: int, address: int, size: int) -> None:
        with self._lock:
            table = self._tables[sid]
            if address + size > TABLE_SIZE:
                data, error = b"", ERR_ACCESS
            else:
                data, error = bytes(table[address:address + size]), 0
        self._status(sid, error, data)

    def _write(self, sid: int, params: bytes) -> None:
        if len(params) < 3:
            self._status(sid, ERR_DATA_LENGTH)
            return
        address, data = struct.unpack_from("<H", params)[0], params[2:]
        with self._lock:
            table = self._tables[sid]
            span = set(range(address, address + len(data)))
            eeprom_locked = table[ADDR_TORQUE_ENABLE] and any(a < ADDR_TORQUE_ENABLE for a in span)
            if address + len(data) > TABLE_SIZE or span & _READ_ONLY or eeprom_locked:
                error = ERR_ACCESS
            else:
                table[address:address + len(data)] = data
                error = 0
        self._status(sid, error)

    def _status(self, sid: int, error: int, params: bytes = b"") -> None:
        with self._lock:
            if sid in self._removed:
                return
            delay_s = 2e-6 * self._tables[sid][ADDR_RETURN_DELAY_TIME] if sid in self._tables else 0.0
            if self._drop:
                self._drop -= 1
                return
            corrupt = self._corrupt > 0
            self._corrupt -= int(corrupt)
        packet = build_packet(sid, bytes([INST_STATUS, error]) + params)
        if corrupt:
            packet = packet[:-1] + bytes([packet[-1] ^ 0xFF])
        self._wire_delay(len(packet), delay_s)
        try:
            os.write(self._master, packet)
        except OSError:
            pass
