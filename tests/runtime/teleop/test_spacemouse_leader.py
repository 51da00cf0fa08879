"""SpaceMouseLeader against a fake hidapi device replaying the real HID report layouts."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError
from vitac.runtime.teleop.leader import LeaderError
from vitac.runtime.teleop.spacemouse_leader import (
    GRIPPER_OPEN_M, SpaceMouseConfig, SpaceMouseLeader, parse_report)

pytestmark = pytest.mark.timeout(10)

PATH = "/dev/hidraw3"
LEFT, RIGHT = 0b01, 0b10                    # button bits: 0 = deadman, 1 = toggle


def translation(x: int, y: int, z: int) -> list[int]:
    return list(struct.pack("<Bhhh", 1, x, y, z))


def rotation(rx: int, ry: int, rz: int) -> list[int]:
    return list(struct.pack("<Bhhh", 2, rx, ry, rz))


def buttons(mask: int) -> list[int]:
    return [3, mask, 0]


class FakeHid:
    """hidapi's ``device``: open_path / read(n, timeout_ms) / close, replaying queued reports."""

    def __init__(self, fail_open: str | None = None):
        self.reports: list[list[int]] = []
        self.opened: bytes | None = None
        self.closed = False
        self.fail_open, self.fail_read = fail_open, None

    def open_path(self, path: bytes) -> None:
        if self.fail_open:
            raise OSError(self.fail_open)
        self.opened = path

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        if self.fail_read:
            raise OSError(self.fail_read)
        return self.reports.pop(0)[:max_length] if self.reports else []

    def close(self) -> None:
        self.closed = True


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def rig():
    dev, clock = FakeHid(), Clock()
    lead = SpaceMouseLeader(SpaceMouseConfig(path=PATH), device_factory=lambda: dev, clock=clock)
    lead.connect()
    yield lead, dev, clock
    lead.disconnect()


def test_reports_parse_as_int16_little_endian():
    """Report 1: translation; 1 with 12 bytes: translation and rotation; 2: rotation; 3: buttons."""
    np.testing.assert_array_equal(parse_report(translation(-350, 1, 300))["t"], [-350, 1, 300])
    both = parse_report(list(struct.pack("<Bhhhhhh", 1, 1, 2, 3, -4, -5, -6)))
    np.testing.assert_array_equal(both["r"], [-4, -5, -6])
    np.testing.assert_array_equal(parse_report(rotation(7, -8, 9))["r"], [7, -8, 9])
    assert parse_report(buttons(3)) == {"buttons": 3} and parse_report([9, 1, 2]) == {}


def test_no_motion_without_the_deadman(rig):
    """Full deflection with the deadman released: zero twist, deadman False."""
    lead, dev, _ = rig
    dev.reports = [translation(350, 0, 0)]
    state = lead.read()
    assert not state.deadman and np.all(state.twist == 0) and state.joints is None and state.arm == "right"


def test_device_axes_map_to_the_base_frame_with_deadzone_and_limits(rig):
    """Right -> base +y, towards the operator -> +x, down -> -z; deadzone 10 %; full scale = max speed; clipped."""
    lead, dev, _ = rig
    dev.reports = [buttons(LEFT), translation(350, 20, 1000), rotation(0, 0, int(0.55 * 350))]
    twist = lead.read().twist
    np.testing.assert_allclose(twist[:3], [0.0, 0.05, -0.05])          # y 20 < deadzone; z clipped
    np.testing.assert_allclose(twist[3:], [0.0, 0.0, -0.25], atol=2e-3)  # (0.55 - 0.1) / 0.9 = 0.5 of 0.5 rad/s
    assert np.all(np.abs(twist[:3]) <= 0.05) and np.all(np.abs(twist[3:]) <= 0.5)


def test_rotation_map_is_a_proper_rotation_of_the_pseudovector():
    """With a reflecting map (det -1), angular velocity is det(M) M s(r), so a right-handed twist stays right-handed."""
    cfg = SpaceMouseConfig(path=PATH, device_to_base=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])
    dev = FakeHid()
    lead = SpaceMouseLeader(cfg, device_factory=lambda: dev, clock=Clock())
    lead.connect()
    dev.reports = [buttons(LEFT), rotation(350, 0, 350)]
    np.testing.assert_allclose(lead.read().twist[3:], [-0.5, 0.0, 0.5])


def test_short_press_toggles_the_gripper_long_press_switches_the_arm(rig):
    """Toggle button: < 0.8 s closes/opens the driven arm's gripper; >= 0.8 s (deadman released) changes arm."""
    lead, dev, clock = rig
    dev.reports = [buttons(RIGHT)]
    lead.read()
    clock.t += 0.2
    dev.reports = [buttons(0)]
    state = lead.read()
    np.testing.assert_allclose(state.grippers, [GRIPPER_OPEN_M, 0.0])
    dev.reports = [buttons(RIGHT)]
    lead.read()
    clock.t += 1.0
    dev.reports = [buttons(0)]
    assert lead.read().arm == "left"
    dev.reports = [buttons(LEFT | RIGHT)]
    lead.read()
    clock.t += 1.0
    dev.reports = [buttons(LEFT)]
    assert lead.read().arm == "left"                     # no arm switch while the deadman is held


def test_silence_zeros_the_twist(rig):
    """No axis report for longer than axis_timeout_s: zero twist even though the last report was a deflection."""
    lead, dev, clock = rig
    dev.reports = [buttons(LEFT), translation(0, 350, 0)]
    assert lead.read().twist[0] == pytest.approx(0.05)
    clock.t += 0.6
    assert np.all(lead.read().twist == 0)


def test_open_failure_names_the_path():
    """A device that cannot be opened: LeaderError with its path and the reason, no fallback."""
    lead = SpaceMouseLeader(SpaceMouseConfig(path=PATH), device_factory=lambda: FakeHid(fail_open="Permission denied"))
    with pytest.raises(LeaderError) as err:
        lead.connect()
    assert err.value.port == PATH and "Permission denied" in err.value.reason


def test_read_error_is_a_leader_error(rig):
    """An unplugged device (hidapi read raises): LeaderError naming the path."""
    lead, dev, _ = rig
    dev.fail_read = "read error"
    with pytest.raises(LeaderError, match="read failed") as err:
        lead.read()
    assert err.value.port == PATH


def test_enumeration_picks_a_3dconnexion_device_or_says_none():
    """Without a path the first 3Dconnexion device is opened; none plugged in is a LeaderError."""
    dev = FakeHid()
    found = [{"vendor_id": 0x1234, "product_id": 1, "path": b"/dev/hidraw0"},
             {"vendor_id": 0x256F, "product_id": 0xC635, "path": b"/dev/hidraw5"}]
    lead = SpaceMouseLeader(SpaceMouseConfig(), device_factory=lambda: dev, enumerate_fn=lambda: found)
    lead.connect()
    assert dev.opened == b"/dev/hidraw5" and lead.port == "/dev/hidraw5"
    with pytest.raises(LeaderError, match="no 3Dconnexion device"):
        SpaceMouseLeader(SpaceMouseConfig(), device_factory=FakeHid, enumerate_fn=lambda: found[:1]).connect()


def test_config_refuses_a_non_permutation_map_and_unsafe_speeds():
    """device_to_base must be a signed permutation; per-axis speed limits at most 0.4: ConfigError naming the field."""
    with pytest.raises(ConfigError, match="device_to_base"):
        build_config(SpaceMouseConfig, {"device_to_base": [[1, 1, 0], [0, 1, 0], [0, 0, 1]]})
    with pytest.raises(ConfigError, match="max_linear_mps"):
        build_config(SpaceMouseConfig, {"max_linear_mps": [0.5, 0.05, 0.05]})
