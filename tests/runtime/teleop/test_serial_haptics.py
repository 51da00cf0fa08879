"""SerialHaptics against the fake microcontroller on a pty: bytes, checksum, acknowledgement, off-when-silent."""
from __future__ import annotations

import os
import time

import pytest

pytest.importorskip("serial")

from vitac.runtime.teleop.fake_haptics_mcu import FakeHapticsMcu, pattern_on  # noqa: E402
from vitac.runtime.teleop.leader import Feedback, LeaderError  # noqa: E402
from vitac.runtime.teleop.serial_haptics import (  # noqa: E402
    SerialHaptics, SerialHapticsConfig, crc8, decode_ack, encode_command)

pytestmark = pytest.mark.timeout(30)

BUZZ = Feedback({"left": 0.5, "right": 1.0}, {"left": "steady", "right": "double"})


@pytest.fixture
def mcu():
    fake = FakeHapticsMcu()
    yield fake
    fake.close()


@pytest.fixture
def haptics(mcu):
    dev = SerialHaptics(SerialHapticsConfig(port=mcu.path, connect_timeout_s=2.0, ack_timeout_s=0.3))
    dev.connect()
    yield dev
    dev.close()


def test_crc8_is_crc8_smbus():
    """crc8 is CRC-8/SMBUS (poly 0x07): the catalogue check value of '123456789' is 0xF4."""
    assert crc8(b"123456789") == 0xF4
    assert crc8(b"") == 0


def test_command_bytes_follow_the_documented_layout():
    """0xA5, seq, left intensity, left pattern, right intensity, right pattern, crc8 of bytes 0-5."""
    packet = encode_command(263, BUZZ)
    assert packet[:6] == bytes([0xA5, 263 & 0xFF, 128, 1, 255, 3])
    assert packet[6] == crc8(packet[:6]) and len(packet) == 7
    off = encode_command(0, Feedback({"left": 0.7, "right": 0.0}, {"left": "off", "right": "off"}))
    assert off[2:6] == bytes(4)                       # pattern off sends intensity 0


def test_ack_with_a_bad_checksum_is_not_taken():
    """decode_ack accepts 0x5A, seq, flags, crc8 and nothing with a flipped bit."""
    ack = bytes([0x5A, 9, 3])
    assert decode_ack(ack + bytes([crc8(ack)])) == (9, 3)
    assert decode_ack(ack + bytes([crc8(ack) ^ 1])) is None


def test_commands_arrive_byte_for_byte_and_drive_the_motors(mcu, haptics):
    """connect sends an all-off command; send() puts the exact bytes on the wire; the motors follow."""
    assert mcu.commands[0] == encode_command(0, Feedback.off())
    seq = haptics.sent
    haptics.send(BUZZ)
    assert mcu.wait_commands(haptics.sent)
    assert mcu.commands[-1] == encode_command(seq, BUZZ)
    assert mcu.motors_on() == (True, True) and mcu.intensity == [128, 255]
    assert mcu.duty(0, 10) == 128 and mcu.duty(1, 100) == 0     # double: off at 100 ms


def test_a_corrupt_command_is_rejected_and_changes_nothing(mcu, haptics):
    """A command with a wrong checksum (or garbage) leaves the motors as they were."""
    bad = bytearray(encode_command(5, BUZZ))
    bad[-1] ^= 0x40
    n = len(mcu.commands)
    fd = os.open(mcu.path, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, b"\x00\x13" + bytes(bad))
        haptics.send(Feedback.off())                  # a good command after the bad one resyncs
    finally:
        os.close(fd)
    assert mcu.wait_commands(n + 1)
    assert mcu.rejected >= 3 and len(mcu.commands) == n + 1 and mcu.motors_on() == (False, False)


def test_motors_go_off_when_commands_stop(mcu, haptics):
    """No valid command for 0.25 s: the device switches both motors off and reports it in the next ack."""
    haptics.send(BUZZ)
    assert mcu.wait_commands(haptics.sent) and mcu.motors_on() == (True, True)
    assert mcu.timed_out.wait(2.0)
    assert mcu.motors_on() == (False, False)
    deadline = time.monotonic() + 2.0
    while not haptics.device_timeouts and time.monotonic() < deadline:
        haptics.send(Feedback.off())
        time.sleep(0.01)
    assert haptics.device_timeouts == 1               # ack flag bit 2: a timeout switched the motors off


def test_keepalive_at_20_hz_keeps_the_motors_on(mcu, haptics):
    """Commands every 50 ms (above the 10 Hz minimum) never trip the 250 ms timeout."""
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        haptics.send(BUZZ)
        time.sleep(0.05)
    assert not mcu.timed_out.is_set() and mcu.motors_on() == (True, True)


def test_close_sends_off_and_is_idempotent(mcu, haptics):
    """close() leaves the motors off; a second close does nothing."""
    haptics.send(BUZZ)
    haptics.close()
    haptics.close()
    assert mcu.wait_commands(haptics.sent) and mcu.commands[-1][2:6] == bytes(4)
    with pytest.raises(LeaderError, match="not connected"):
        haptics.send(BUZZ)


def test_a_device_that_never_acknowledges_fails_connect_with_the_port():
    """A board without the sketch (no acknowledgement): LeaderError naming the port, not a silent success."""
    with FakeHapticsMcu(ack=False) as silent:
        dev = SerialHaptics(SerialHapticsConfig(port=silent.path, connect_timeout_s=0.3))
        with pytest.raises(LeaderError) as err:
            dev.connect()
        assert err.value.port == silent.path and "no acknowledgement" in err.value.reason


def test_a_device_that_stops_acknowledging_is_a_fault(mcu, haptics):
    """The device goes quiet mid-run: send() raises LeaderError after ack_timeout_s."""
    mcu.ack = False
    deadline = time.monotonic() + 3.0
    with pytest.raises(LeaderError, match="stopped acknowledging"):
        while time.monotonic() < deadline:
            haptics.send(BUZZ)
            time.sleep(0.02)


def test_unplugged_board_is_a_leader_error(mcu, haptics):
    """The board disappears (pty closed): send() raises LeaderError naming the port; close() still works."""
    mcu.close()
    deadline = time.monotonic() + 3.0
    with pytest.raises(LeaderError) as err:
        while time.monotonic() < deadline:
            haptics.send(BUZZ)
            time.sleep(0.02)
    assert err.value.port == mcu.path
    haptics.close()


def test_missing_port_names_it(tmp_path):
    """Opening a port that does not exist: LeaderError with the path."""
    with pytest.raises(LeaderError) as err:
        SerialHaptics(SerialHapticsConfig(port=str(tmp_path / "ttyACM7"))).connect()
    assert err.value.port.endswith("ttyACM7") and "cannot open" in err.value.reason


def test_patterns_match_the_sketch_timing():
    """pulse: 150 ms on / 150 off; double: on 0-80 and 160-240 of a 600 ms period; steady always; off never."""
    assert [pattern_on(2, t) for t in (0, 149, 150, 299, 300)] == [True, True, False, False, True]
    assert [pattern_on(3, t) for t in (0, 79, 80, 160, 239, 240, 599)] == [True, True, False, True, True, False, False]
    assert pattern_on(1, 12345) and not pattern_on(0, 0)
