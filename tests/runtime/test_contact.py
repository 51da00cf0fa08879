"""Tactile contact extraction (paper IV-C) recovers synthetic GelSight contacts; the centre weight is eq. 4."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vitac.runtime.benches.synthetic_tactile import (TactileScene, random_scene, render_reference, render_tactile,
                                                     wrap_axis_angle)
from vitac.runtime.config import build_config
from vitac.runtime.contact import Contact, ContactConfig, ContactExtractor, centre_weight, draw_contact
from vitac.runtime.errors import ConfigError, InputError

POS_TOL_PX = 2.0
ANGLE_TOL_DEG = 3.0


def _errors(contact: Contact, truth) -> tuple[float, float]:
    pos = math.hypot(contact.u - truth.u, contact.v - truth.v)
    ang = abs(math.degrees(wrap_axis_angle(contact.angle_rad - truth.angle_rad)))
    return pos, ang


def _check_accuracy(scenes, use_reference: bool, config: ContactConfig | None = None) -> None:
    bad = []
    for scene in scenes:
        img, truth = render_tactile(scene)
        ex = ContactExtractor(config, reference=render_reference(scene) if use_reference else None)
        c = ex.extract(img)
        if c is None:
            bad.append(("missed", scene))
            continue
        pos, ang = _errors(c, truth)
        round_blob = scene.kind == "blob" and scene.width_px > 0.75 * scene.length_px
        if pos > POS_TOL_PX or (ang > ANGLE_TOL_DEG and not round_blob):
            bad.append((round(pos, 2), round(ang, 2), c.method, scene))
    assert not bad, f"{len(bad)} of {len(scenes)} frames off: {bad[:3]}"


def _scenes(seed: int, n: int, **overrides) -> list[TactileScene]:
    rng = np.random.default_rng(seed)
    return [random_scene(rng, 480, **overrides) for _ in range(n)]


def test_random_contacts_with_reference_frame_within_2px_and_3deg():
    """With a reference frame: bands and blobs, both polarities, markers, texture, noise -> <= 2 px, <= 3 deg."""
    _check_accuracy(_scenes(11, 80), use_reference=True)


def test_random_contacts_without_reference_within_2px_and_3deg():
    """Without a reference frame (illumination estimated per frame) the same tolerances hold."""
    _check_accuracy(_scenes(12, 80), use_reference=False)


@pytest.mark.parametrize("polarity", ["bright", "dark"])
def test_configured_polarity_finds_its_imprints(polarity):
    """A fixed polarity setting recovers imprints of that polarity, with or without a reference."""
    scenes = _scenes(13 if polarity == "bright" else 14, 20, polarity=polarity)
    cfg = ContactConfig(polarity=polarity)
    _check_accuracy(scenes[:10], use_reference=False, config=cfg)
    _check_accuracy(scenes[10:], use_reference=True, config=cfg)


@pytest.mark.parametrize("centre, angle_deg", [
    ((239.5, 120.0), 0.0),       # horizontal band in the upper half, off both side edges
    ((239.5, 300.0), 25.0),      # tilted, crossing left and right edges
    ((350.0, 239.5), 90.0),      # vertical band on the right, off top and bottom
    ((150.0, 239.5), -70.0),     # steep band crossing top and bottom
])
def test_band_off_the_edges_gives_centre_line_midpoint_and_band_angle(centre, angle_deg):
    """A band running off two opposite edges yields its centre line's midpoint and its direction."""
    scene = TactileScene(centre=centre, angle_rad=math.radians(angle_deg), width_px=80, polarity="bright",
                         markers=True, noise_sd=3.0, gel_seed=3, noise_seed=4)
    img, truth = render_tactile(scene)
    for ex in (ContactExtractor(), ContactExtractor(reference=render_reference(scene))):
        c = ex.extract(img)
        assert c is not None and c.method == "pca"
        pos, ang = _errors(c, truth)
        assert pos <= POS_TOL_PX and ang <= ANGLE_TOL_DEG, (pos, ang)
        assert c.minor_px < 0.3 * c.major_px      # elongated along the band


def test_photometric_imprints_with_reference_use_colour_within_2px():
    """GelSight-style colour-shaded indentations (flat middle) are found from the per-colour change."""
    scenes = _scenes(17, 30, style="photometric")
    _check_accuracy(scenes, use_reference=True)


def test_grey_signal_misses_what_colour_finds_on_photometric_imprints():
    """With colour off, the grey change of a colour-shaded band loses one flank: colour is what makes it work."""
    scene = TactileScene(style="photometric", centre=(239.5, 240.0), angle_rad=math.radians(10), width_px=90,
                         contrast=60, markers=False, gradient=0.5, noise_sd=2.0)
    img, truth = render_tactile(scene)
    ref = render_reference(scene)
    grey = ContactExtractor(ContactConfig(colour=False, close_size=0.0), reference=ref).extract(img)
    colour = ContactExtractor(reference=ref).extract(img)
    assert colour is not None and _errors(colour, truth)[0] <= POS_TOL_PX
    assert grey is None or _errors(grey, truth)[0] > 5 * POS_TOL_PX


def test_closing_joins_the_two_flanks_of_a_flat_bottomed_imprint():
    """Two bright flanks with a dark gap between them give the centre of both once closed, one flank without."""
    img = np.full((480, 480, 3), 100, np.uint8)
    img[:, 180:225] = 160                          # left flank, u 180..224
    img[:, 245:300] = 160                          # right flank, u 245..299 (wider: the larger contour)
    ref = np.full((480, 480, 3), 100, np.uint8)
    joined = ContactExtractor(reference=ref).extract(img)
    apart = ContactExtractor(ContactConfig(close_size=0.0), reference=ref).extract(img)
    assert joined is not None and abs(joined.u - 239.5) < 2.0
    assert apart is not None and abs(apart.u - 272.0) < 2.0


def test_imprint_running_off_one_edge_gives_its_visible_centroid():
    """An imprint cut by one image side only (an object end entering the pad) gives the centroid of what is visible."""
    scene = TactileScene(kind="blob", centre=(-30.0, 200.0), angle_rad=math.radians(15), length_px=260, width_px=90,
                         markers=True, noise_sd=3.0, gel_seed=5, noise_seed=6)
    img, _ = render_tactile(scene)
    vv, uu = np.mgrid[:480, :480]
    du, dv = uu - scene.centre[0], vv - scene.centre[1]
    c, s = math.cos(scene.angle_rad), math.sin(scene.angle_rad)
    inside = ((du * c + dv * s) / 130) ** 2 + ((-du * s + dv * c) / 45) ** 2 < 1
    visible = np.array([uu[inside].mean(), vv[inside].mean()])
    for ex in (ContactExtractor(), ContactExtractor(reference=render_reference(scene))):
        found = ex.extract(img)
        assert found is not None and found.method == "pca"
        assert math.hypot(found.u - visible[0], found.v - visible[1]) <= POS_TOL_PX


@pytest.mark.parametrize("drift", [25, -25])
def test_brightness_drift_since_the_reference_is_compensated(drift):
    """A sensor 25 grey levels brighter or darker than its reference frame still gives the contact."""
    scene = TactileScene(centre=(239.5, 200.0), angle_rad=math.radians(8), width_px=70, noise_sd=2.0)
    img, truth = render_tactile(scene)
    img = np.clip(img.astype(int) + drift, 0, 255).astype(np.uint8)
    ref = render_reference(scene)
    for colour in (True, False):
        c = ContactExtractor(ContactConfig(colour=colour), reference=ref).extract(img)
        assert c is not None and _errors(c, truth)[0] <= POS_TOL_PX
        blind = ContactExtractor(ContactConfig(colour=colour, drift_compensation=False), reference=ref).extract(img)
        assert blind is None or _errors(blind, truth)[0] > 10 * POS_TOL_PX   # the whole pad lit up


def test_no_contact_images_give_none():
    """Untouched gels (gradients, markers, noise; with and without a reference) give no contact."""
    rng = np.random.default_rng(15)
    for _ in range(20):
        scene = random_scene(rng, 480, kind="none", markers=bool(rng.random() < 0.8), noise_sd=float(rng.uniform(1, 6)))
        img, truth = render_tactile(scene)
        assert not truth.contact
        assert ContactExtractor().extract(img) is None
        assert ContactExtractor(reference=render_reference(scene)).extract(img) is None


def test_markers_alone_are_not_contact_and_reference_cancels_them():
    """Large, high-contrast markers on a flat gel are not taken for contact, either polarity setting."""
    scene = TactileScene(kind="none", markers=True, marker_radius_px=6.0, gradient=0.0, noise_sd=2.0)
    img, _ = render_tactile(scene)
    for polarity in ("auto", "dark", "bright"):
        assert ContactExtractor(ContactConfig(polarity=polarity)).extract(img) is None
    ref = render_reference(scene)
    ex = ContactExtractor(ContactConfig(polarity="auto", threshold=6.0), reference=ref)
    assert ex.extract(img) is None                # markers cancel even at a low threshold


def test_faint_imprint_below_threshold_is_no_contact():
    """An imprint weaker than the threshold is "no contact", not a guess."""
    scene = TactileScene(kind="blob", contrast=8.0, noise_sd=1.0, markers=False)
    img, _ = render_tactile(scene)
    assert ContactExtractor(reference=render_reference(scene)).extract(img) is None


def test_blob_inside_the_pad_uses_the_ellipse_fit():
    """A contact fully inside the image is characterised by the ellipse fit, with its axes."""
    scene = TactileScene(kind="blob", centre=(200.0, 260.0), angle_rad=math.radians(35), length_px=180, width_px=90,
                         markers=True, noise_sd=3.0)
    img, truth = render_tactile(scene)
    c = ContactExtractor(reference=render_reference(scene)).extract(img)
    assert c is not None and c.method == "ellipse"
    pos, ang = _errors(c, truth)
    assert pos <= POS_TOL_PX and ang <= ANGLE_TOL_DEG
    assert abs(c.major_px - 180) < 8 and abs(c.minor_px - 90) < 8
    assert abs(c.area_px - math.pi * 90 * 45) < 0.05 * math.pi * 90 * 45


def test_pca_fallback_for_contours_too_small_or_degenerate_for_an_ellipse():
    """Contours with < 5 points or no area (a 1-px line) fall back to PCA, still located right."""
    cfg = ContactConfig(blur_sigma=0.0, min_area_fraction=1e-4, working_size_px=200, threshold=50)
    ex = ContactExtractor(cfg)
    img = np.full((100, 100, 3), 120, np.uint8)
    img[40:42, 60:62] = 255                       # 2 x 2 px: a 4-point contour
    c = ex.extract(img)
    assert c is not None and c.method == "pca"
    assert (c.u, c.v) == pytest.approx((60.5, 40.5))
    img = np.full((100, 100, 3), 120, np.uint8)
    img[30, 20:51] = 255                          # a horizontal 1-px line: zero contour area
    c = ex.extract(img)
    assert c is not None and c.method == "pca"
    assert (c.u, c.v) == pytest.approx((35.0, 30.0)) and abs(c.angle_rad) < 1e-9


def test_other_resolutions_and_grey_input():
    """240 and 96 px frames work (coordinates in their own pixels); a grey (H, W) frame equals its RGB."""
    scene = random_scene(np.random.default_rng(16), 480, kind="band", polarity="bright")
    for size in (240, 96):
        small = TactileScene(**{**scene.__dict__, "size": size, "centre": tuple(np.multiply(scene.centre, size / 480)),
                                "width_px": scene.width_px * size / 480, "marker_radius_px": 4 * size / 480,
                                "marker_spacing_px": 40 * size / 480})
        img, truth = render_tactile(small)
        c = ContactExtractor(reference=render_reference(small)).extract(img)
        assert c is not None
        pos, ang = _errors(c, truth)
        assert pos <= POS_TOL_PX * size / 480 + 0.5 and ang <= ANGLE_TOL_DEG
    img, _ = render_tactile(scene)
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    assert ContactExtractor().extract(grey) == ContactExtractor().extract(img)


@pytest.mark.parametrize("bad, what", [
    (np.zeros((480, 480, 3), np.float32), "float32"),
    (np.zeros((480, 480, 4), np.uint8), "(480, 480, 4)"),
    (np.zeros((1, 480, 480, 3), np.uint8), "(1, 480, 480, 3)"),
    (np.zeros((4, 4, 3), np.uint8), "(4, 4, 3)"),
    ([[1, 2, 3]], "list"),
])
def test_bad_tactile_inputs_are_input_errors_naming_the_argument(bad, what):
    """Wrong type, dtype, ndim, channels or size -> InputError naming `tactile` and what was given."""
    with pytest.raises(InputError) as exc:
        ContactExtractor().extract(bad)
    assert exc.value.name == "tactile" and what in str(exc.value)


def test_reference_from_a_stack_of_frames_is_their_mean():
    """set_reference((N, H, W, 3)) uses the frames' mean; an empty or float stack is refused."""
    scene = TactileScene(kind="blob", centre=(300.0, 200.0), markers=True, noise_sd=4.0)
    img, truth = render_tactile(scene)
    stack = np.stack([render_reference(scene, noise_seed=k) for k in range(8)])
    ex = ContactExtractor()
    ex.set_reference(stack)
    assert ex.reference_shape == (480, 480, 3)
    mean = np.rint(stack.mean(axis=0)).astype(np.uint8)
    assert ex.extract(img) == ContactExtractor(reference=mean).extract(img)
    assert _errors(ex.extract(img), truth)[0] <= POS_TOL_PX
    for bad in (stack[:0], stack.astype(np.float32)):
        with pytest.raises(InputError, match="reference"):
            ex.set_reference(bad)


def test_reference_shape_mismatch_and_bad_reference_are_input_errors():
    """A frame unlike the reference, or a bad reference, is refused with the argument named."""
    ex = ContactExtractor(reference=np.full((480, 480, 3), 100, np.uint8))
    with pytest.raises(InputError) as exc:
        ex.extract(np.full((240, 240, 3), 100, np.uint8))
    assert exc.value.name == "tactile" and "(480, 480, 3)" in str(exc.value)
    with pytest.raises(InputError) as exc:
        ContactExtractor(reference=np.zeros((480, 480), np.float64))
    assert exc.value.name == "reference"
    ex.clear_reference()
    assert ex.reference_shape is None and ex.extract(np.full((240, 240, 3), 100, np.uint8)) is None


@pytest.mark.parametrize("data, field", [
    ({"polarity": "up"}, "polarity"), ({"threshold": 0}, "threshold"), ({"min_ellipse_points": 4}, "min_ellipse_points"),
    ({"blur_sigma": -1}, "blur_sigma"), ({"thresh": 3}, "thresh"),
])
def test_invalid_contact_config_is_a_config_error(data, field):
    """Bad settings name their field."""
    with pytest.raises(ConfigError) as exc:
        build_config(ContactConfig, data)
    assert exc.value.field == field


def test_centre_weight_matches_hand_computed_values():
    """w = exp(-||p - c|| / ||c||): 1 at the centre, exp(-1) at the corner and for NaN (no contact)."""
    c = np.array([239.5, 239.5])
    norm_c = math.hypot(239.5, 239.5)
    p = np.array([[239.5, 239.5], [0.0, 0.0], [339.5, 239.5], [239.5, 139.5], [np.nan, np.nan], [479.0, 479.0]])
    expected = [1.0, math.exp(-1.0), math.exp(-100 / norm_c), math.exp(-100 / norm_c), math.exp(-1.0),
                math.exp(-math.hypot(239.5, 239.5) / norm_c)]
    np.testing.assert_allclose(centre_weight(p, c), expected, rtol=1e-12)
    chunk = np.broadcast_to(p[None], (3, 6, 2))                      # (B, k, 2) works too
    assert centre_weight(chunk, c).shape == (3, 6)
    assert float(centre_weight(np.array([239.5, 239.5]), c)) == 1.0  # a single (2,) point


def test_centre_weight_bad_shapes_are_input_errors():
    """Contact pixels must be (..., 2) and the centre (2,) and non-zero."""
    with pytest.raises(InputError, match="contact_uv"):
        centre_weight(np.zeros((5, 3)), np.array([1.0, 1.0]))
    with pytest.raises(InputError, match="centre_uv"):
        centre_weight(np.zeros((5, 2)), np.array([1.0, 1.0, 1.0]))
    with pytest.raises(InputError, match="centre_uv"):
        centre_weight(np.zeros((5, 2)), np.array([0.0, 0.0]))


def test_draw_contact_marks_the_image_without_touching_the_input():
    """The live-view overlay returns a new image that differs only where the contact is drawn."""
    scene = TactileScene(kind="blob", centre=(240.0, 240.0), markers=False)
    img, _ = render_tactile(scene)
    before = img.copy()
    c = ContactExtractor().extract(img)
    out = draw_contact(img, c)
    np.testing.assert_array_equal(img, before)
    assert out.shape == img.shape and (out != img).any() and (out[240, 240] == (255, 40, 40)).all()
    np.testing.assert_array_equal(draw_contact(img, None), img)
