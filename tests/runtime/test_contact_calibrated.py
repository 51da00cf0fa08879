"""Contact extraction on a real sensor's terms: calibration, per-pixel drift, pieces, several contacts (issue 15).

The frames imitate what failed on real GelSight Mini frames: a bright LED hotspot at the pad's
centre, a dark vignetted border and housing, colour gradients, a dot grid, per-pixel noise
larger at the border, a 14-17 grey-level brightness change between the reference and later
frames that scales the bright centre more than the dark rim (a gain), a faint wire broken into
pieces, a soft cloth changing the image by ~10 grey levels.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vitac.runtime.contact import ContactConfig, ContactExtractor
from vitac.runtime.contact.calibration import SensorCalibration
from vitac.runtime.contact.extractor import ReferenceMissing

H = W = 240


def _gel(rng: np.random.Generator) -> np.ndarray:
    """The untouched gel, float (H, W, 3): hotspot, vignette, colour gradients, markers, housing."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    r = np.hypot(x - W / 2, y - H / 2) / (W / 2)
    base = 70 + 120 * np.exp(-(r / 0.55) ** 2)                      # LED hotspot in the middle
    img = np.stack([base + 25 * (x / W - 0.5), base + 20 * (y / H - 0.5), base - 15 * (x / W - 0.5)], axis=2)
    img *= np.clip(1.25 - r, 0.25, 1.0)[..., None]                  # darker border
    img[r > 0.97] = 12.0                                             # housing
    for cy in range(12, H, 16):                                      # dot markers
        for cx in range(12, W, 16):
            if math.hypot(cx - W / 2, cy - H / 2) < 0.9 * W / 2:
                cv2.circle(img, (cx, cy), 2, (35, 35, 35), -1)
    return img


def _frame(gel: np.ndarray, rng: np.random.Generator, gain: float = 1.0, offset: float = 0.0,
           imprint: np.ndarray | None = None) -> np.ndarray:
    noise_std = 1.5 + 2.0 * (gel.mean(axis=2, keepdims=True) < 80)
    img = gain * gel + offset + rng.normal(0.0, 1.0, gel.shape) * noise_std
    if imprint is not None:
        img = img + imprint
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _line_imprint(u: float, v: float, angle_deg: float, width: float, strength: float, gaps: bool) -> np.ndarray:
    """A wire of ``width`` px through (u, v) at ``angle`` brightening by ``strength``; ``gaps`` breaks it."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    a = math.radians(angle_deg)
    across = -(x - u) * math.sin(a) + (y - v) * math.cos(a)
    along = (x - u) * math.cos(a) + (y - v) * math.sin(a)
    prof = strength * np.exp(-(across / (width / 2)) ** 2)
    prof *= (np.abs(along) < 70)
    if gaps:
        prof *= (np.abs(np.sin(along / 9.0)) > 0.45)               # a faint wire in pieces
    return np.repeat(prof[..., None], 3, axis=2)


def _blob(u: float, v: float, radius: float, strength: float) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    prof = strength * np.exp(-((x - u) ** 2 + (y - v) ** 2) / (2 * (radius / 2) ** 2))
    return np.repeat(prof[..., None], 3, axis=2)


@pytest.fixture(scope="module")
def sensor():
    rng = np.random.default_rng(0)
    gel = _gel(rng)
    calibration = SensorCalibration.from_frames(np.stack([_frame(gel, rng) for _ in range(20)]), "mini-0001")
    return gel, calibration, rng


def _extractor(calibration: SensorCalibration) -> ContactExtractor:
    ex = ContactExtractor(ContactConfig(require_reference=True))
    ex.set_calibration(calibration)
    return ex


def test_calibration_measures_the_region_and_round_trips(sensor, tmp_path):
    gel, cal, _ = sensor
    assert 0.55 < cal.valid_fraction < 0.8        # the housing and the dark rim are not gel
    h, w = cal.noise.shape
    assert cal.noise[h // 2, w // 2] < cal.noise[int(0.2 * h), w // 2] + 1.0
    back = SensorCalibration.load(cal.save(tmp_path / "mini.npz"))
    assert back.sensor_id == "mini-0001" and np.array_equal(back.reference, cal.reference)
    np.testing.assert_allclose(back.noise, cal.noise)
    (tmp_path / "bad.npz").write_bytes(b"not a calibration")
    with pytest.raises(Exception, match="tactile_calibration"):
        SensorCalibration.load(tmp_path / "bad.npz")


@pytest.mark.parametrize("gain,offset", [(1.0, 0.0), (0.92, -3.0), (1.08, 2.0), (1.0, 15.0), (1.0, -17.0)])
def test_no_false_contact_after_a_brightness_change(sensor, gain, offset):
    """A frame without contact, 14-17 grey levels brighter or darker at the hotspot (a gain, so the dark rim
    changes less): no contact. The old single-offset model reported one at the rim."""
    gel, cal, rng = sensor
    ex = _extractor(cal)
    for _ in range(3):
        assert ex.extract(_frame(gel, rng, gain, offset)) is None


def test_without_a_reference_a_real_sensor_refuses(sensor):
    gel, _, rng = sensor
    ex = ContactExtractor(ContactConfig(require_reference=True))
    with pytest.raises(ReferenceMissing, match="without a reference"):
        ex.extract(_frame(gel, rng))


@pytest.mark.parametrize("gain", [1.0, 0.93])
def test_a_faint_wire_in_pieces_is_one_contact_on_its_line(sensor, gain):
    """A wire 4 px wide changing the image by 14 levels, broken into pieces: one contact, pieces merged, on the
    wire's centre line within 3 px, at its angle within 4 deg."""
    gel, cal, rng = sensor
    ex = _extractor(cal)
    u0, v0, ang = 130.0, 110.0, 25.0
    c = ex.extract(_frame(gel, rng, gain, 0.0, _line_imprint(u0, v0, ang, 4.0, 14.0, gaps=True)))
    assert c is not None and c.pieces >= 2 and c.method == "merged"
    a = math.radians(ang)
    across = abs(-(c.u - u0) * math.sin(a) + (c.v - v0) * math.cos(a))
    along = abs((c.u - u0) * math.cos(a) + (c.v - v0) * math.sin(a))
    assert across < 3.0 and along < 12.0
    assert abs(math.degrees(c.angle_rad) - ang) < 4.0


def test_a_soft_cloth_under_the_old_fixed_threshold_is_found(sensor):
    """A cloth pressing a 40 px patch by 10 grey levels (under the fixed 15): found from the measured noise."""
    gel, cal, rng = sensor
    c = _extractor(cal).extract(_frame(gel, rng, imprint=_blob(100.0, 125.0, 40.0, 10.0)))
    assert c is not None and math.hypot(c.u - 100.0, c.v - 125.0) < 4.0
    assert 0.0 < c.confidence < 1.0


def test_two_contacts_are_both_reported(sensor):
    gel, cal, rng = sensor
    frame = _frame(gel, rng, imprint=_blob(80.0, 90.0, 24.0, 30.0) + _blob(160.0, 150.0, 36.0, 30.0))
    found = _extractor(cal).extract_all(frame)
    assert len(found) == 2 and found[0].n_contacts == 2
    centres = sorted((round(c.u), round(c.v)) for c in found)
    assert np.allclose(centres, [(80, 90), (160, 150)], atol=3)
    assert found[0].area_px > found[1].area_px  # largest first: the 36 px one


def test_a_refreshed_reference_keeps_the_sensor_noise_and_region(sensor):
    """At every grasp the reference is refreshed (gripper open, no contact); noise and region stay."""
    gel, cal, rng = sensor
    ex = _extractor(cal)
    ex.set_reference(_frame(gel, rng, 0.95, 0.0))
    assert ex.calibration is cal
    assert ex.extract(_frame(gel, rng, 0.95, 0.0)) is None
    assert ex.extract(_frame(gel, rng, 0.95, 0.0, _blob(120.0, 120.0, 30.0, 25.0))) is not None
