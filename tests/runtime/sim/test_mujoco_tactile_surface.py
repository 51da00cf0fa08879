"""The MuJoCo pad's texture and shear: material coordinates, relief that moves with the object, marker shear."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.sim.mujoco.tactile_surface import (PadCamera, material_coordinates, relief_map, relief_strip,
                                                      shear_field)
from vitac.runtime.sim.objects import get_preset

PIXEL_M = 0.25e-3
CAMERA = PadCamera(np.zeros(3), np.eye(3), PIXEL_M, (96, 96))
D_M = 0.0068  # gel surface distance [m]


def _rod_depth(y_m: float = 0.0, radius_m: float = 0.002, axis_z_m: float = -0.0082) -> np.ndarray:
    """Depth (96, 96) of a rod along camera x at height ``y_m``, its axis ``-axis_z_m`` from the camera."""
    rows = np.arange(96)
    y = ((96 - 1) / 2.0 - rows) * PIXEL_M
    dy = y - y_m
    depth = np.full((96, 96), np.inf)
    inside = np.abs(dy) < radius_m
    depth[inside, :] = (-axis_z_m - np.sqrt(radius_m ** 2 - dy[inside] ** 2))[:, None]
    return depth


def _rod_polyline(shift_m: float = 0.0, y_m: float = 0.0, stretch: float = 1.0, axis_z_m: float = -0.0082):
    """A straight rod along +x through the camera view, vertex 0 (the held end) at x = -0.1 m + shift."""
    rest = np.arange(41) * 0.005
    x = -0.1 + shift_m + rest * stretch
    return np.stack([x, np.full_like(x, y_m), np.full_like(x, axis_z_m)], axis=1), rest


def test_material_coordinates_are_rest_arc_and_signed_offset_under_stretch():
    """s is the rest arc (stretch does not move the texture against the material), c the signed offset."""
    poly, rest = _rod_polyline(stretch=1.05)
    pts = np.array([[-0.1 + 0.0105 * 1.05, 0.001, -0.008],      # 10.5 mm of rest arc, 1 mm to the left (+y)
                    [-0.1 + 0.0402 * 1.05, -0.0015, -0.0079]])  # 40.2 mm, 1.5 mm to the right
    s, c = material_coordinates(pts, poly, rest)
    assert s == pytest.approx([0.0105, 0.0402], abs=1e-9)
    assert c == pytest.approx([np.hypot(0.001, 0.0002), -np.hypot(0.0015, 0.0003)], abs=1e-9)
    with pytest.raises(InputError, match="rest_arc_m"):
        material_coordinates(pts, poly, rest[:-1])
    with pytest.raises(InputError, match="polyline"):
        material_coordinates(pts, poly[:1], rest[:1])


def test_relief_moves_with_the_material():
    """Slide the rod 1.5 mm (6 px) through the view: the relief pattern moves 6 px with it."""
    preset = get_preset("cable")
    depth = _rod_depth()
    a = relief_map(depth, CAMERA, D_M, *_rod_polyline(), preset, 15e-6)
    b = relief_map(depth, CAMERA, D_M, *_rod_polyline(shift_m=6 * PIXEL_M), preset, 15e-6)
    rows = np.flatnonzero(np.isfinite(depth[:, 0]))
    assert rows.size > 10 and np.all(a[np.isinf(depth)] == 0)
    ra, rb = a[rows], b[rows]
    assert np.abs(ra - rb).mean() > 0.3 * np.abs(ra).mean()             # the pattern is not uniform
    np.testing.assert_allclose(rb[:, 6:], ra[:, :-6], atol=0.05 * float(np.abs(ra).max()))


def test_relief_differs_per_preset_and_scales_with_amplitude():
    """The unseen rope's twist is another pattern than the seen cable's braid; the std is the amplitude."""
    depth = _rod_depth()
    rows = np.isfinite(depth)
    cable = relief_map(depth, CAMERA, D_M, *_rod_polyline(), get_preset("cable"), 15e-6)[rows]
    rope = relief_map(depth, CAMERA, D_M, *_rod_polyline(), get_preset("rope"), 15e-6)[rows]
    assert abs(np.corrcoef(cable, rope)[0, 1]) < 0.5
    assert float(cable.std()) == pytest.approx(15e-6, rel=0.35)
    half = relief_map(depth, CAMERA, D_M, *_rod_polyline(), get_preset("cable"), 7.5e-6)[rows]
    np.testing.assert_allclose(half, 0.5 * cable, rtol=1e-5, atol=1e-12)
    for name in ("shoelace", "cable", "towel", "cloth", "rope", "napkin"):
        strip, pitch = relief_strip(get_preset(name), 0.02)
        assert strip.std() == pytest.approx(1.0, rel=1e-3) and pitch == get_preset(name).texture_period_m / 6


def test_shear_is_force_times_thickness_over_modulus_and_area():
    """A uniform tangential force over a wide contact displaces its middle by F t / (G A), in image axes."""
    contact = np.zeros((96, 96), bool)
    contact[20:76, 20:76] = True                                          # 14 x 14 mm
    area = contact.sum() * PIXEL_M ** 2
    f = shear_field(np.array([0.2, 0.1]), contact, PIXEL_M, 0.002, 5e4, 0.005)
    expect = np.array([0.2, 0.1]) * 0.002 / (5e4 * area) / PIXEL_M          # [px] along camera x, y
    assert f[48, 48, 0] == pytest.approx(expect[0], rel=0.02)
    assert f[48, 48, 1] == pytest.approx(-expect[1], rel=0.02)            # image rows go down: -camera y
    assert np.abs(f[0, 0]).max() < 0.01 * np.abs(f[48, 48]).max()         # 3.5 sigma from the contact: at rest
    capped = shear_field(np.array([50.0, 0.0]), contact, PIXEL_M, 0.002, 5e4, 0.001)
    assert float(np.abs(capped[..., 0]).max()) == pytest.approx(0.001 / PIXEL_M, rel=1e-3)
    assert shear_field(np.zeros(2), contact, PIXEL_M, 0.002, 5e4, 0.001) is None
    assert shear_field(np.array([1.0, 0.0]), np.zeros((96, 96), bool), PIXEL_M, 0.002, 5e4, 0.001) is None
