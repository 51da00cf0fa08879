"""DynamixelLeader through the real dynamixel-sdk against a fake Protocol 2.0 bus on a pty."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("dynamixel_sdk")

from dynamixel_sdk import PacketHandler  # noqa: E402

from vitac.runtime.config import build_config  # noqa: E402
from vitac.runtime.errors import ConfigError  # noqa: E402
from vitac.runtime.teleop.dynamixel_leader import (  # noqa: E402
    DynamixelLeader, DynamixelLeaderConfig, sync_read_time_s, ticks_to_rad)
from vitac.runtime.teleop.fake_dynamixel import (  # noqa: E402
    ADDR_RETURN_DELAY_TIME, INST_SYNC_READ, FakeDynamixelBus, dynamixel_crc16, stuff, unstuff)
from vitac.runtime.teleop.fake_haptics_mcu import FakeHapticsMcu  # noqa: E402
from vitac.runtime.teleop.leader import Feedback, LeaderError  # noqa: E402
from vitac.runtime.teleop.serial_haptics import SerialHaptics, SerialHapticsConfig  # noqa: E402

pytestmark = pytest.mark.timeout(30)

LEFT_IDS, RIGHT_IDS = [1, 2, 3, 4, 5, 6, 7], [11, 12, 13, 14, 15, 16, 17]
LEFT_TRIGGER, RIGHT_TRIGGER = 8, 18
ALL_IDS = LEFT_IDS + [LEFT_TRIGGER] + RIGHT_IDS + [RIGHT_TRIGGER]
SIGNS = [1, -1, 1, 1, -1, 1, 1]
FOLLOWER_Q = np.array([-1.2, -1.4, 1.1, 0.4, 2.0, 0.6, 0.1, 1.2, -1.4, -1.1, 0.4, -2.0, 0.6, -0.1])


def _config(left_port: str, right_port: str, **extra) -> DynamixelLeaderConfig:
    arm = {"trigger_open_rad": 0.0, "trigger_closed_rad": -0.8, "joint_signs": SIGNS}
    # a 60 ms status margin keeps the tests steady on a loaded 2-core machine, where the fake's thread
    # may wait that long for a core (the default, 2 ms, is for a real bus); it costs time only on faults
    extra = {"packet_timeout_margin_ms": 60.0} | extra
    return DynamixelLeaderConfig(left={"port": left_port, "joint_ids": LEFT_IDS, "trigger_id": LEFT_TRIGGER, **arm},
                                 right={"port": right_port, "joint_ids": RIGHT_IDS, "trigger_id": RIGHT_TRIGGER, **arm},
                                 **extra)


@pytest.fixture
def buses():
    """One fake bus per arm."""
    left = FakeDynamixelBus(LEFT_IDS + [LEFT_TRIGGER])
    right = FakeDynamixelBus(RIGHT_IDS + [RIGHT_TRIGGER])
    yield left, right
    left.close()
    right.close()


@pytest.fixture
def leader(buses):
    lead = DynamixelLeader(_config(buses[0].path, buses[1].path))
    lead.connect()
    yield lead
    lead.disconnect()


def _bus_of(buses, sid):
    return buses[0] if sid < 10 else buses[1]


def test_raw_angle_is_centred_ticks_times_two_pi_over_4096():
    """ticks 2048 -> 0 rad, 3072 -> pi/2, negative and multi-turn positions stay linear."""
    np.testing.assert_allclose(ticks_to_rad([2048, 3072, 1024, 0, -2048, 2048 + 4096]),
                               [0, math.pi / 2, -math.pi / 2, -math.pi, -2 * math.pi, 2 * math.pi])


def test_read_time_formula_says_57600_baud_is_too_slow_for_30_hz():
    """Eight servos at 57600 baud take > 30 ms on the wire; the defaults take < 3 ms per arm."""
    assert sync_read_time_s(8, 57600, latency_ms=0.0) > 0.030
    assert sync_read_time_s(8, 1_000_000) < 0.003


def test_fake_crc_and_stuffing_match_the_sdk():
    """The fake's CRC-16 equals dynamixel-sdk's table CRC; stuffing round-trips FF FF FD."""
    rng = np.random.default_rng(0)
    sdk = PacketHandler(2.0)
    for n in (1, 7, 64):
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        assert dynamixel_crc16(data) == sdk.updateCRC(0, list(data), len(data))
    body = b"\x55\x00\xff\xff\xfd\x01\xff\xff\xfd"
    assert stuff(body) == b"\x55\x00\xff\xff\xfd\xfd\x01\xff\xff\xfd\xfd"
    assert unstuff(stuff(body)) == body


def test_reads_positions_including_negative_and_multi_turn(buses, leader):
    """Raw angles follow the signed 32-bit present position of every servo, in joint order."""
    ticks = {sid: 2048 + 97 * k for k, sid in enumerate(ALL_IDS)}
    ticks[3], ticks[12], ticks[15] = -1500, -70000, 2048 + 3 * 4096
    for sid, t in ticks.items():
        _bus_of(buses, sid).set_position_ticks(sid, t)
    buses[0].set_velocity_ticks(2, -10)
    _, raw, vel = leader.read_raw()
    expected = ticks_to_rad([ticks[s] for s in LEFT_IDS + RIGHT_IDS + [LEFT_TRIGGER, RIGHT_TRIGGER]])
    np.testing.assert_allclose(raw, expected)
    assert raw[2] < 0 and raw[8] < -100
    assert vel[1] == pytest.approx(-10 * 0.229 * 2 * math.pi / 60)


def test_triggers_map_linearly_to_the_gripper_range(buses, leader):
    """Closed raw angle -> 0 m, open -> 0.025 m, half-way -> 0.0125 m, beyond -> clipped, a turn away -> same."""
    leader.calibrate(FOLLOWER_Q)
    for ticks, opening in ((2048 - 521, 0.0), (2048, 0.025), (2048 - 261, 0.0125), (2048 + 300, 0.025),
                           (2048 - 261 + 4096, 0.0125)):
        buses[0].set_position_ticks(LEFT_TRIGGER, ticks)
        assert leader.read().grippers[0] == pytest.approx(opening, abs=1e-4)


def test_one_sync_read_per_bus_per_tick_and_both_arms_on_one_bus():
    """Both arms on one bus: connect works, and each read is exactly one SYNC_READ instruction."""
    with FakeDynamixelBus(ALL_IDS) as bus:
        lead = DynamixelLeader(_config(bus.path, bus.path))
        lead.connect()
        try:
            bus.set_position_ticks(14, -300)
            before = [i for i, _ in bus.instructions].count(INST_SYNC_READ)
            for _ in range(5):
                _, raw, _ = lead.read_raw()
            assert [i for i, _ in bus.instructions].count(INST_SYNC_READ) - before == 5
            assert raw[10] == pytest.approx(ticks_to_rad(-300))
        finally:
            lead.disconnect()


def test_connect_writes_return_delay_time_zero(buses, leader):
    """Every servo's return delay time (factory 250 = 500 us) is 0 after connect."""
    for sid in ALL_IDS:
        assert _bus_of(buses, sid).register(sid, ADDR_RETURN_DELAY_TIME) == 0


def test_calibration_round_trip_save_load_apply_and_rewrap(buses, leader, tmp_path):
    """calibrate -> joints equal the follower pose; saved, loaded by a new leader; a servo a turn away is re-wrapped."""
    rng = np.random.default_rng(1)
    for sid in ALL_IDS:
        _bus_of(buses, sid).set_position_ticks(sid, int(rng.integers(-3000, 7000)))
    leader.config.calibration_file = str(tmp_path / "cal.json")
    leader.calibrate(FOLLOWER_Q)
    np.testing.assert_allclose(leader.read().joints, FOLLOWER_Q, atol=1e-12)
    assert (tmp_path / "cal.json").exists() and not (tmp_path / "cal.json.tmp").exists()

    other = DynamixelLeader(_config(buses[0].path, buses[1].path, calibration_file=str(tmp_path / "cal.json")))
    leader.disconnect()
    other.connect()
    try:
        np.testing.assert_allclose(other.calibration.offset, leader.calibration.offset)
        np.testing.assert_allclose(other.read().joints, FOLLOWER_Q, atol=1e-12)
        # the left axis-3 servo and right axis-1 servo power up one turn away
        buses[0].set_position_ticks(3, buses[0].position_ticks(3) - 4096)
        buses[1].set_position_ticks(11, buses[1].position_ticks(11) + 4096)
        moved = other.read().joints
        assert moved[2] == pytest.approx(FOLLOWER_Q[2] - SIGNS[2] * 2 * math.pi)
        assert moved[7] == pytest.approx(FOLLOWER_Q[7] + SIGNS[0] * 2 * math.pi)
        other.rewrap(FOLLOWER_Q + 0.3)
        np.testing.assert_allclose(other.read().joints, FOLLOWER_Q, atol=1e-12)
    finally:
        other.disconnect()


def test_calibration_with_other_signs_is_refused(buses, leader, tmp_path):
    """A calibration file whose signs differ from the config's is a ConfigError naming calibration_file."""
    leader.calibrate(FOLLOWER_Q)
    leader.save_calibration(tmp_path / "cal.json")
    flipped = _config(buses[0].path, buses[1].path)
    flipped.left.joint_signs = [-s for s in SIGNS]
    with pytest.raises(ConfigError, match="calibration_file"):
        DynamixelLeader(flipped).load_calibration(tmp_path / "cal.json")


def test_read_before_calibration_is_an_error_not_raw_angles(leader):
    """Uncalibrated read() raises LeaderError instead of passing raw servo angles as joints."""
    with pytest.raises(LeaderError, match="not calibrated"):
        leader.read()


def test_missing_servo_at_connect_names_port_and_id(buses):
    """A servo that does not answer PING: LeaderError naming the port, the id and the joint."""
    buses[1].remove_servo(15)
    lead = DynamixelLeader(_config(buses[0].path, buses[1].path))
    with pytest.raises(LeaderError) as err:
        lead.connect()
    assert err.value.port == buses[1].path
    assert "servo id 15 (yumi_joint_4_r)" in err.value.reason and "PING" in err.value.reason


def test_servo_lost_while_running_is_a_fault_naming_it(buses, leader):
    """A servo that stops answering mid-run: read raises LeaderError with its id, never a stale value."""
    leader.read_raw()
    buses[0].remove_servo(LEFT_TRIGGER)
    with pytest.raises(LeaderError) as err:
        leader.read_raw()
    assert err.value.port == buses[0].path and "servo id 8 (left trigger)" in err.value.reason


def test_one_dropped_or_corrupt_status_packet_is_retried(buses, leader):
    """A lost or bad-CRC status packet costs one immediate retry; the read still succeeds."""
    buses[0].set_position_ticks(4, 1000)
    buses[1].drop_next_status(1)
    _, raw, _ = leader.read_raw()
    assert leader.retried_reads == 1 and raw[3] == pytest.approx(ticks_to_rad(1000))
    buses[0].corrupt_next_status(1)
    leader.read_raw()
    assert leader.retried_reads == 2


def test_two_failed_reads_in_a_row_are_a_fault_even_if_every_servo_answers(buses, leader):
    """Packets lost twice in a row: LeaderError saying so (and that every servo answers PING)."""
    buses[0].drop_next_status(2 * 8)                  # every status packet of two sync reads
    with pytest.raises(LeaderError, match="failed 2 times in a row.*every servo answers PING"):
        leader.read_raw()


def test_unplugged_adapter_is_a_leader_error(buses, leader):
    """The bus disappears mid-run (pty closed, as an unplugged USB adapter): LeaderError naming the port."""
    leader.read_raw()
    buses[1].close()
    with pytest.raises(LeaderError) as err:
        leader.read_raw()
    assert err.value.port == buses[1].path


def test_port_that_does_not_exist_names_it(tmp_path):
    """Opening a missing serial port: LeaderError with the path, no fallback."""
    missing = str(tmp_path / "ttyUSB9")
    with pytest.raises(LeaderError) as err:
        DynamixelLeader(_config(missing, missing)).connect()
    assert err.value.port == missing and "cannot open" in err.value.reason


def test_config_refuses_duplicate_ids_on_one_bus_and_unknown_baud():
    """Two servos with one id on a shared bus, or a baud the SDK cannot open: ConfigError naming the field."""
    base = _config("/dev/ttyUSB0", "/dev/ttyUSB0").model_dump()
    base["right"]["trigger_id"] = 3
    with pytest.raises(ConfigError, match="servo id 3 is used twice"):
        build_config(DynamixelLeaderConfig, base)
    base = _config("/dev/ttyUSB0", "/dev/ttyUSB1").model_dump() | {"baud_rate": 12345}
    with pytest.raises(ConfigError, match="baud_rate"):
        build_config(DynamixelLeaderConfig, base)
    base = _config("/dev/ttyUSB0", "/dev/ttyUSB1").model_dump()
    base["left"]["joint_signs"][0] = 0
    with pytest.raises(ConfigError, match="left.joint_signs"):
        build_config(DynamixelLeaderConfig, base)


def test_feedback_reaches_the_haptic_device_and_disconnect_turns_it_off(buses):
    """send_feedback drives the given HapticDevice; disconnect leaves the motors off."""
    with FakeHapticsMcu() as mcu:
        haptics = SerialHaptics(SerialHapticsConfig(port=mcu.path, connect_timeout_s=2.0))
        lead = DynamixelLeader(_config(buses[0].path, buses[1].path), haptics=haptics)
        lead.connect()
        lead.send_feedback(Feedback({"left": 1.0, "right": 0.0}, {"left": "pulse", "right": "off"}))
        lead.disconnect()
        assert mcu.wait_commands(haptics.sent)
        assert any(c[2:4] == bytes([255, 2]) for c in mcu.commands)
        assert mcu.commands[-1][2:6] == bytes(4)


def test_reads_on_an_emulated_wire_at_1_mbaud_and_57600_are_whole():
    """With wire time emulated, both arms on two buses at 1 Mbit/s and all 16 servos on one bus at 57600 read
    every servo, in one sync read per bus per tick. (How long a read takes is ``vitac bench teleop``'s; the
    default baud's reason is the arithmetic: 16 servos at 57600 need more wire time than a 30 Hz tick.)"""
    assert sync_read_time_s(16, 57600, latency_ms=0) > 1 / 30 > sync_read_time_s(8, 1_000_000, latency_ms=1.0)
    left = FakeDynamixelBus(LEFT_IDS + [LEFT_TRIGGER], baud=1_000_000)
    right = FakeDynamixelBus(RIGHT_IDS + [RIGHT_TRIGGER], baud=1_000_000)
    lead = DynamixelLeader(_config(left.path, right.path, packet_timeout_margin_ms=300.0))  # success path only
    try:
        lead.connect()
        for _ in range(3):
            _, raw, _ = lead.read_raw()
            assert raw.shape == (16,) and np.all(np.isfinite(raw))
    finally:
        lead.disconnect()
        left.close()
        right.close()
    with FakeDynamixelBus(ALL_IDS, baud=57600) as slow_bus:
        slow = DynamixelLeader(_config(slow_bus.path, slow_bus.path, baud_rate=57600,
                                       packet_timeout_margin_ms=300.0))
        try:
            slow.connect()
            _, raw, _ = slow.read_raw()
            assert raw.shape == (16,) and np.all(np.isfinite(raw))
        finally:
            slow.disconnect()
