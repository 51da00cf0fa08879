"""The GelSight-like optical model (Taxim/TACTO style) renders depth maps that contact extraction reads unchanged."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vitac.runtime.benches.synthetic_tactile import band_centre_line_midpoint, wrap_axis_angle
from vitac.runtime.benches.tactile_optics import (accuracy, cylinder_depth, hem_depth, line_coordinates,
                                                  no_contact_depth)
from vitac.runtime.config import build_config
from vitac.runtime.contact import ContactExtractor
from vitac.runtime.errors import ConfigError, InputError
from vitac.runtime.sim.mujoco.tactile_optics import (GelSightOptics, GelSightRenderer, reference_image,
                                                     render_gelsight)

OPTICS = GelSightOptics()


@pytest.fixture(scope="module")
def renderers():
    return {n: GelSightRenderer(OPTICS, n, n) for n in (96, 160, 480)}


def _errors(contact, truth_uv, truth_angle):
    return (math.hypot(contact.u - truth_uv[0], contact.v - truth_uv[1]),
            abs(math.degrees(wrap_axis_angle(contact.angle_rad - truth_angle))))


def test_no_contact_image_equals_the_reference(renderers):
    """An object short of the gel (or nothing in view) renders bitwise as the reference frame."""
    for n, r in renderers.items():
        ref = r.reference()
        assert np.array_equal(r.render(no_contact_depth((n, n), OPTICS)), ref)
        assert np.array_equal(r.render(np.full((n, n), np.inf)), ref)
        assert np.array_equal(render_gelsight(np.full((n, n), 1.0), OPTICS), ref)
        assert np.array_equal(reference_image(n, n, OPTICS), ref)
    assert ContactExtractor(reference=renderers[160].reference()).extract(
        renderers[160].render(no_contact_depth((160, 160), OPTICS), frame=3)) is None


def test_contact_image_is_the_reference_beyond_the_deformation(renderers):
    """Pixels farther from the contact than the elastomer's spread are exactly the reference; the imprint is not."""
    r = renderers[160]
    depth = cylinder_depth((160, 160), OPTICS, (80.0, 70.0), math.radians(15), 0.004, 0.0006)
    img, ref = r.render(depth), r.reference()
    _, across = line_coordinates((160, 160), (80.0, 70.0), math.radians(15))
    contact_half_px = math.sqrt(0.002 ** 2 - 0.0014 ** 2) / r.pixel_m
    far = np.abs(across) > contact_half_px + r.margin_px + 1
    assert far.mean() > 0.5
    assert np.array_equal(img[far], ref[far])
    near = np.abs(across) < contact_half_px
    assert np.abs(img[near].astype(int) - ref[near]).max(axis=-1).mean() > 20


CROSSING = [  # centre as fractions of the image, angle [deg], diameter [m], press [m]
    ((0.5, 0.5), 0.0, 0.002, 0.0004),
    ((0.5, 0.35), 20.0, 0.004, 0.0006),
    ((0.62, 0.5), 75.0, 0.006, 0.0008),
    ((0.4, 0.58), -30.0, 0.008, 0.0005),
    ((0.55, 0.45), -80.0, 0.003, 0.0009),
    ((0.45, 0.6), 10.0, 0.0075, 0.001),
]


@pytest.mark.parametrize("size, tol_px", [(96, 1.0), (160, 1.0), (480, 1.5)])
def test_extractor_finds_a_pressed_cable_within_1px_and_3deg(renderers, size, tol_px):
    """A cylinder (2-8 mm) across the pad: centre-line midpoint within 1 px and axis within 3 deg (480 px: 1.5 px,
    the extractor's 4x working downscale quantises axis-aligned edges)."""
    r = renderers[size]
    ex = ContactExtractor(reference=r.reference())
    bad = []
    for k, ((fu, fv), angle_deg, diameter, press) in enumerate(CROSSING):
        centre, angle = (fu * size, fv * size), math.radians(angle_deg)
        c = ex.extract(r.render(cylinder_depth((size, size), OPTICS, centre, angle, diameter, press), frame=k))
        assert c is not None
        pos, ang = _errors(c, band_centre_line_midpoint(size, centre, angle), angle)
        if pos > tol_px or ang > 3.0:
            bad.append((k, round(pos, 2), round(ang, 2)))
    assert not bad, bad


def test_extractor_on_random_cables_and_on_short_cables_and_hems(renderers):
    """Random crossing cables at 96 px, short cables inside the pad (ellipse fit) and cloth hems: <= 1 px, <= 3 deg."""
    pos, ang, missed = accuracy(20, size=96, seed=5)
    assert missed == 0 and max(pos) <= 1.0 and max(ang) <= 3.0, (max(pos), max(ang))
    r = renderers[160]
    ex = ContactExtractor(reference=r.reference())
    for (fu, fv), angle_deg, diameter, length, press in [((0.5, 0.5), 30.0, 0.004, 0.010, 0.0006),
                                                         ((0.4, 0.6), -60.0, 0.003, 0.008, 0.0005)]:
        centre, angle = (fu * 160, fv * 160), math.radians(angle_deg)
        c = ex.extract(r.render(cylinder_depth((160, 160), OPTICS, centre, angle, diameter, press, length)))
        assert c is not None and c.method == "ellipse"
        p, a = _errors(c, centre, angle)
        assert p <= 1.0 and a <= 3.0, (p, a)
    for (fu, fv), angle_deg, press in [((0.5, 0.4), -8.0, 0.0007), ((0.55, 0.5), 80.0, 0.0009)]:
        centre, angle = (fu * 160, fv * 160), math.radians(angle_deg)
        c = ex.extract(r.render(hem_depth((160, 160), OPTICS, centre, angle, press)))
        assert c is not None
        p, a = _errors(c, band_centre_line_midpoint(160, centre, angle), angle)
        assert p <= 1.0 and a <= 3.0, (p, a)


def test_deeper_indentation_gives_a_stronger_wider_imprint(renderers):
    """Pressing deeper raises the imprint's summed colour change and widens the extracted contact."""
    r = renderers[160]
    ref = r.reference().astype(int)
    ex = ContactExtractor(reference=r.reference())
    signals, widths = [], []
    for press in (0.0002, 0.0004, 0.0006, 0.0008, 0.001):
        img = r.render(cylinder_depth((160, 160), OPTICS, (80.0, 80.0), math.radians(10), 0.005, press))
        signals.append(int(np.abs(img.astype(int) - ref).sum()))
        widths.append(ex.extract(img).minor_px)
    assert all(b > a for a, b in zip(signals, signals[1:])), signals
    assert all(b > a for a, b in zip(widths, widths[1:])), widths
    capped = OPTICS.model_copy(update={"max_indentation_m": 0.0005})
    rc = GelSightRenderer(capped, 160, 160)
    h = rc.indentation(cylinder_depth((160, 160), capped, (80.0, 80.0), 0.0, 0.005, 0.001))
    assert h.max() == np.float32(0.0005) and h.min() == 0.0     # the gel bottoms out at max_indentation_m


def _marker_centroids(darkness: np.ndarray, rest_px: np.ndarray, half: int) -> np.ndarray:
    out = []
    for u0, v0 in rest_px:
        iu, iv = int(round(u0)), int(round(v0))
        win = darkness[iv - half:iv + half + 1, iu - half:iu + half + 1]
        vv, uu = np.mgrid[iv - half:iv + half + 1, iu - half:iu + half + 1]
        out.append(((uu * win).sum() / win.sum(), (vv * win).sum() / win.sum()))
    return np.array(out)


def test_shear_moves_the_markers_by_the_given_pixels_and_not_the_shading():
    """A uniform shear of (2.6, -1.7) px moves every marker by that; without markers shear changes nothing."""
    quiet = OPTICS.model_copy(update={"noise_std": 0.0})
    plain_cfg = quiet.model_copy(update={"marker_pitch_m": 0.0})
    n = 160
    painted, plain = GelSightRenderer(quiet, n, n), GelSightRenderer(plain_cfg, n, n)
    shift = np.array([2.6, -1.7])
    shear = np.broadcast_to(shift.astype(np.float32), (n, n, 2)).copy()
    depth = np.full((n, n), np.inf)
    bare = plain.render(depth).astype(float).sum(axis=-1)
    dark_rest = bare - painted.render(depth).astype(float).sum(axis=-1)
    dark_moved = bare - painted.render(depth, shear).astype(float).sum(axis=-1)
    pitch = quiet.marker_pitch_m / painted.pixel_m
    count = int(n // pitch) + 1
    grid = (n - 1 - (count - 1) * pitch) / 2.0 + pitch * np.arange(2, count - 2)
    rest = np.array([(a, b) for a in grid for b in grid])
    half = int(pitch / 2) - 1
    c0 = _marker_centroids(dark_rest, rest, half)
    c1 = _marker_centroids(dark_moved, rest + shift, half)
    assert np.abs(c0 - rest).max() < 0.05
    assert np.abs(c1 - c0 - shift).max() < 0.1
    cable = cylinder_depth((n, n), plain_cfg, (80.0, 80.0), 0.3, 0.004, 0.0006)
    assert np.array_equal(plain.render(cable, shear), plain.render(cable))
    swirl = np.random.default_rng(0).normal(0.0, 2.0, (n, n, 2))
    assert np.array_equal(plain.render(cable, swirl), plain.render(cable))
    assert not np.array_equal(painted.render(cable, swirl), painted.render(cable))


def test_output_is_rgb_uint8_of_the_depth_map_size_and_deterministic():
    """Any (H, W) gives uint8 (H, W, 3); the same frame twice is the same image, another frame other noise."""
    r = GelSightRenderer(OPTICS, 120, 200)
    depth = cylinder_depth((120, 200), OPTICS, (100.0, 60.0), 0.2, 0.004, 0.0006)
    img = r.render(depth, frame=2)
    assert img.dtype == np.uint8 and img.shape == (120, 200, 3)
    assert np.array_equal(img, r.render(depth, frame=2))
    other = r.render(depth, frame=3)
    assert not np.array_equal(img, other) and np.abs(img.astype(int) - other).max() <= 8 * OPTICS.noise_std + 1
    assert r.reference(frame=3).shape == (120, 200, 3)
    relief = np.zeros((120, 200))
    assert not np.array_equal(r.render(depth, relief_m=relief), r.render(depth))    # the caller's relief is used


@pytest.mark.parametrize("kwargs, name", [
    ({"depth_m": np.full((96, 96, 1), np.inf)}, "depth_m"),
    ({"depth_m": np.full((80, 96), np.inf)}, "depth_m"),
    ({"depth_m": [[1.0] * 96] * 96}, "depth_m"),
    ({"depth_m": np.where(np.eye(96) > 0, np.nan, 1.0)}, "depth_m"),
    ({"depth_m": np.full((96, 96), -0.001)}, "depth_m"),
    ({"shear_px": np.zeros((96, 96))}, "shear_px"),
    ({"shear_px": np.full((96, 96, 2), np.nan)}, "shear_px"),
    ({"relief_m": np.full((96, 96), np.inf)}, "relief_m"),
])
def test_bad_input_is_an_input_error_naming_the_field(kwargs, name):
    """Wrong shape, non-arrays, NaN or negative depth, bad shear or relief: InputError naming the argument."""
    r = GelSightRenderer(OPTICS, 96, 96)
    args = {"depth_m": np.full((96, 96), np.inf), **kwargs}
    with pytest.raises(InputError) as info:
        r.render(**args)
    assert info.value.name == name and name in str(info.value)
    if name == "depth_m" and np.shape(args["depth_m"]) != (80, 96):     # (80, 96) is a fine size for a new renderer
        with pytest.raises(InputError, match="depth_m"):
            render_gelsight(args["depth_m"], OPTICS)


@pytest.mark.parametrize("data, field", [
    ({"max_indentation_m": 0.003}, "max_indentation_m"),
    ({"gel_surface_distance_m": 0.001}, "gel_surface_distance_m"),
    ({"marker_pitch_m": 0.0004}, "marker_pitch_m"),
    ({"noise_std": -1.0}, "noise_std"),
    ({"ambient_rgb": [300.0, 0.0, 0.0]}, "ambient_rgb"),
    ({"leds": [{"azimuth_deg": 0.0, "elevation_deg": 0.0, "colour_rgb": [1, 1, 1]}]}, "leds"),
])
def test_invalid_optics_are_config_errors(data, field):
    """Impossible optics (indentation through the gel, camera in front of it, overlapping markers) are refused."""
    with pytest.raises(ConfigError, match=field):
        build_config(GelSightOptics, data)


def test_the_elastomer_spreads_the_deformation_beyond_the_contact(renderers):
    """The gel around the object's contact is deformed too (the skirt of width ~sigma_s), and smoothly."""
    r = renderers[480]
    depth = cylinder_depth((480, 480), OPTICS, (240.0, 240.0), math.radians(5), 0.004, 0.0006)
    _, across = line_coordinates((480, 480), (240.0, 240.0), math.radians(5))
    contact_half_px = math.sqrt(0.002 ** 2 - 0.0014 ** 2) / r.pixel_m
    ring = (np.abs(across) > contact_half_px + 3) & (np.abs(across) < contact_half_px + r.spread_px)
    change = np.abs(r.render(depth).astype(int) - r.reference()).max(axis=-1)
    assert change[ring].mean() > 15, change[ring].mean()
    assert r.gel_height(r.indentation(depth))[ring].min() > 0
