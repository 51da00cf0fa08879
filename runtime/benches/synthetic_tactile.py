"""Synthetic GelSight-like tactile (and top-camera-like) images with a known contact.

Used by the contact-extraction tests, ``vitac bench contact`` and the episode-compression
study (``docs/episode-compression.md``). It is a test-image generator, not the simulator's
renderer (:mod:`vitac.runtime.sim` renders the simulated sensor): it draws what a
GelSight-type pad looks like to the contact pipeline of paper section IV-C —

- an illuminated gel: per-channel colour gradients from the side LEDs plus vignetting,
- optional dark dot markers on a jittered grid,
- the object's imprint: a ``"band"`` (a cable, shoelace or hem crossing the whole pad,
  running off two opposite edges) or a ``"blob"`` (an elliptical press, e.g. the object's
  end) at a known centre and angle, brighter (``"bright"``) or darker (``"dark"``) than the
  gel, with a dome profile, one-sided shading and optional fabric texture — or, with
  ``style="photometric"``, as a real GelSight shows a smooth indentation: colour shading on
  its slopes (each colour lit from another side) and a nearly unchanged flat middle,
- Gaussian sensor noise.

Conventions as the rest of the project: RGB ``uint8 (H, W, 3)``, pixel ``u`` = column,
``v`` = row, pixel centres at integers, angles w.r.t. ``+u`` in (-pi/2, pi/2] (a band
direction is an axis, not a vector). Every length is in [px] of the generated image.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Literal

import cv2
import numpy as np

__all__ = ["TactileTruth", "TactileScene", "render_tactile", "render_reference", "random_scene",
           "band_centre_line_midpoint", "render_top", "wrap_axis_angle"]


def wrap_axis_angle(angle_rad: float) -> float:
    """An axis direction [rad] wrapped into (-pi/2, pi/2]."""
    a = math.fmod(angle_rad + math.pi / 2, math.pi)
    if a <= 0:
        a += math.pi
    return a - math.pi / 2


@dataclasses.dataclass(frozen=True)
class TactileTruth:
    """Ground truth of a synthetic tactile image.

    Attributes:
        u, v: contact point [px]; for a band the midpoint of its centre line inside the
            image, for a blob its centre; NaN when there is no contact.
        angle_rad: the imprint's major-axis direction w.r.t. ``+u``, in (-pi/2, pi/2].
        kind: ``"band"``, ``"blob"`` or ``"none"``.
    """

    u: float
    v: float
    angle_rad: float
    kind: str

    @property
    def contact(self) -> bool:
        return self.kind != "none"


@dataclasses.dataclass(frozen=True)
class TactileScene:
    """Everything that defines one synthetic tactile image (lengths in [px] at ``size``).

    ``gel_seed`` fixes the illumination and marker layout (shared with the reference frame),
    ``noise_seed`` the sensor noise and fabric texture.
    """

    size: int = 480
    kind: Literal["band", "blob", "none"] = "band"
    centre: tuple[float, float] = (240.0, 240.0)   # a point on the band's centre line / the blob centre [px]
    angle_rad: float = 0.0
    width_px: float = 70.0                           # band width / blob minor axis (full length) [px]
    length_px: float = 160.0                         # blob major axis (full length) [px]; unused for bands
    polarity: Literal["bright", "dark"] = "bright"
    style: Literal["press", "photometric"] = "press"  # see render_tactile
    contrast: float = 60.0                           # imprint depth at its crest [grey levels]
    shading: float = 0.25                            # one-sided shading across the imprint, fraction of contrast
    texture: bool = False                            # fabric (towel/cloth) weave on the imprint
    markers: bool = True
    marker_radius_px: float = 4.0
    marker_spacing_px: float = 40.0
    gradient: float = 1.0                            # illumination gradient strength (0 = flat gel)
    noise_sd: float = 3.0                            # sensor noise [grey levels]
    gel_seed: int = 0
    noise_seed: int = 0


def band_centre_line_midpoint(size: int, point: tuple[float, float], angle_rad: float) -> tuple[float, float]:
    """Midpoint [px] of the part of the line through ``point`` at ``angle_rad`` inside the image.

    The image spans ``[-0.5, size - 0.5]`` on both axes (pixel centres at integers).
    Raises ValueError if the line misses the image.
    """
    lo, hi = -0.5, size - 0.5
    d = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    p = np.asarray(point, dtype=float)
    t0, t1 = -np.inf, np.inf
    for k in range(2):
        if abs(d[k]) < 1e-12:
            if not lo <= p[k] <= hi:
                raise ValueError("line misses the image")
            continue
        a, b = (lo - p[k]) / d[k], (hi - p[k]) / d[k]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    if t0 > t1:
        raise ValueError("line misses the image")
    m = p + 0.5 * (t0 + t1) * d
    return float(m[0]), float(m[1])


def _gel(scene: TactileScene) -> np.ndarray:
    """The untouched, illuminated gel with markers, float32 (H, W, 3) RGB, no noise."""
    n = scene.size
    rng = np.random.default_rng(scene.gel_seed)
    x = (np.arange(n, dtype=np.float32) - (n - 1) / 2) / (n / 2)
    xx, yy = np.meshgrid(x, x)
    g = scene.gradient
    tilt = rng.uniform(-0.3, 0.3, size=3)
    vignette = 1.0 - 0.18 * g * (xx ** 2 + yy ** 2)
    r = (150 + 45 * g * (xx + tilt[0] * yy)) * vignette
    gr = (140 + 35 * g * (yy + tilt[1] * xx)) * vignette
    b = (165 - 45 * g * (xx + tilt[2] * yy)) * vignette
    img = np.stack([r, gr, b], axis=-1).astype(np.float32)
    if scene.markers:
        s = scene.marker_spacing_px
        offs = rng.uniform(0, s, size=2)
        centres = [(cu + rng.normal(0, 1.0), cv + rng.normal(0, 1.0))
                   for cu in np.arange(offs[0] - s, n + s, s) for cv in np.arange(offs[1] - s, n + s, s)]
        dots = np.zeros((n, n), np.float32)
        scale = 8  # sub-pixel (anti-aliased) discs: draw at 8x with a shift
        for cu, cv in centres:
            cv2.circle(dots, (int(round(cu * scale)), int(round(cv * scale))), int(round(scene.marker_radius_px * scale)),
                       1.0, -1, lineType=cv2.LINE_AA, shift=3)
        img *= (1.0 - 0.65 * np.clip(dots, 0, 1))[..., None]
    return img


def _imprint(scene: TactileScene) -> tuple[np.ndarray, TactileTruth, np.ndarray]:
    """Imprint intensity float32 (H, W) in [grey levels] (positive = brighter), its truth, and the
    normalised distance ``rho`` from the imprint's axis (``< 1`` inside)."""
    n = scene.size
    if scene.kind == "none":
        return np.zeros((n, n), np.float32), TactileTruth(math.nan, math.nan, math.nan, "none"), np.full((n, n), np.inf)
    c, s = math.cos(scene.angle_rad), math.sin(scene.angle_rad)
    ax = np.arange(n, dtype=np.float32)
    uu, vv = np.meshgrid(ax - scene.centre[0], ax - scene.centre[1])
    along = uu * c + vv * s           # along the major axis
    across = -uu * s + vv * c         # across it
    hw = scene.width_px / 2
    if scene.kind == "band":
        rho = np.abs(across) / hw      # 0 on the centre line, 1 on the band edge
        mu, mv = band_centre_line_midpoint(n, scene.centre, scene.angle_rad)
        truth = TactileTruth(mu, mv, wrap_axis_angle(scene.angle_rad), "band")
    elif scene.kind == "blob":
        rho = np.sqrt((along / (scene.length_px / 2)) ** 2 + (across / hw) ** 2)
        truth = TactileTruth(float(scene.centre[0]), float(scene.centre[1]), wrap_axis_angle(scene.angle_rad), "blob")
    else:
        raise ValueError(f"unknown imprint kind {scene.kind!r}")
    # soft edge ~1.5 px wide, dome profile inside, one-sided shading across the imprint
    edge = np.clip((1.0 - rho) * hw / 1.5 + 0.5, 0.0, 1.0)
    dome = np.sqrt(np.clip(1.0 - rho ** 2, 0.0, 1.0))
    level = 0.75 + 0.25 * dome + scene.shading * np.clip(across / hw, -1, 1)
    out = scene.contrast * edge * level
    if scene.texture:
        rng = np.random.default_rng(scene.noise_seed + 7919)
        weave = 0.5 + 0.5 * np.sin(2 * np.pi * along / 9.0) * np.sin(2 * np.pi * across / 7.0)
        fuzz = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 2.0)
        out *= np.clip(0.6 + 0.4 * weave + 0.3 * fuzz, 0.2, 1.4)
    sign = 1.0 if scene.polarity == "bright" else -1.0
    return (sign * out).astype(np.float32), truth, rho


def _finish(img: np.ndarray, scene: TactileScene) -> np.ndarray:
    if scene.noise_sd > 0:
        rng = np.random.default_rng(scene.noise_seed)
        img = img + rng.normal(0, scene.noise_sd, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_tactile(scene: TactileScene) -> tuple[np.ndarray, TactileTruth]:
    """A synthetic tactile image, RGB ``uint8 (size, size, 3)``, and its ground truth.

    ``style="press"``: the imprint changes the light of every channel by about the same
    amount (a white-ish or dark press). ``style="photometric"``: as a real GelSight sees a
    smooth indentation — each colour is lit from one side (red from ``+u``, green from ``-v``,
    blue from ``-u``), so the imprint shows as colour shading on its slopes, strongest
    half-way down, with only a faint (25 %) overall change in its flat middle.
    """
    gel = _gel(scene)
    imprint, truth, rho = _imprint(scene)
    if scene.style == "photometric" and scene.kind != "none":
        height = np.clip(1.0 - rho ** 2, 0.0, 1.0) ** 2
        gv, gu = np.gradient(height)
        shade = np.stack([gu, -gv, -gu], axis=-1)
        shade /= max(float(np.abs(shade).max()), 1e-9)
        sign = 1.0 if scene.polarity == "bright" else -1.0
        img = gel + scene.contrast * (shade + sign * 0.25 * height[..., None]).astype(np.float32)
    else:
        img = gel + imprint[..., None] * np.array([1.0, 0.95, 0.9], np.float32)
    return _finish(img, scene), truth


def render_reference(scene: TactileScene, noise_seed: int | None = None) -> np.ndarray:
    """The untouched gel of ``scene`` (same illumination and markers, fresh noise), RGB uint8."""
    ref = dataclasses.replace(scene, kind="none", noise_seed=scene.noise_seed + 1 if noise_seed is None else noise_seed)
    return _finish(_gel(ref), ref)


def random_scene(rng: np.random.Generator, size: int = 480, *, kind: str | None = None, **overrides) -> TactileScene:
    """A random scene whose truth is well defined.

    Bands cross the pad from one side to the opposite one with both band edges inside the
    image at both ends (so the visible imprint is a parallelogram whose centroid is the
    midpoint of its centre line); blobs lie fully inside the pad. Polarity, contrast,
    shading, markers, texture and noise vary too; ``overrides`` fix any field.
    """
    kind = kind or str(rng.choice(["band", "band", "blob"]))
    f = size / 480.0
    common = dict(size=size, kind=kind, polarity=str(rng.choice(["bright", "dark"])),
                  contrast=float(rng.uniform(40, 80)), shading=float(rng.uniform(0.0, 0.3)),
                  texture=bool(rng.random() < 0.3), markers=bool(rng.random() < 0.7),
                  marker_radius_px=4.0 * f, marker_spacing_px=40.0 * f,
                  gradient=float(rng.uniform(0.3, 1.2)), noise_sd=float(rng.uniform(1.0, 5.0)),
                  gel_seed=int(rng.integers(1 << 30)), noise_seed=int(rng.integers(1 << 30)))
    common.update(overrides)
    if kind == "band":
        width = float(rng.uniform(40, 110)) * f
        for _ in range(1000):
            angle = float(rng.uniform(-math.pi / 4, math.pi / 4))
            vertical = bool(rng.random() < 0.5)
            offset = float(rng.uniform(0.2, 0.8)) * (size - 1)
            mid = (size - 1) / 2
            # the band centre line crosses u = -0.5 and u = size-0.5 (or v for a vertical band)
            half_extent = abs(math.tan(angle)) * size / 2 + width / (2 * math.cos(angle))
            if offset - half_extent < 0 or offset + half_extent > size - 1:
                continue
            if vertical:
                centre, angle = (offset, mid), wrap_axis_angle(math.pi / 2 - angle)
            else:
                centre = (mid, offset)
            common.setdefault("width_px", width)
            return TactileScene(centre=centre, angle_rad=angle, **common)
        raise RuntimeError("could not place a band")  # pragma: no cover - unreachable for sane sizes
    if kind == "blob":
        length = float(rng.uniform(80, 200)) * f
        width = float(rng.uniform(0.35, 0.8)) * length
        r = length / 2 + 4 * f
        centre = (float(rng.uniform(r, size - 1 - r)), float(rng.uniform(r, size - 1 - r)))
        common.setdefault("width_px", width)
        common.setdefault("length_px", length)
        return TactileScene(centre=centre, angle_rad=float(rng.uniform(-math.pi / 2, math.pi / 2)), **common)
    return TactileScene(**common)


def render_top(size: int = 480, seed: int = 0) -> np.ndarray:
    """A top-camera-like RGB uint8 image: dark pad, a crumpled textured object, two grey grippers, noise.

    Only for codec measurements (bytes per frame); it has no ground truth.
    """
    rng = np.random.default_rng(seed)
    n = size
    img = np.full((n, n, 3), 28, np.float32)
    img += cv2.GaussianBlur(rng.normal(0, 6, (n, n)).astype(np.float32), (0, 0), 3.0)[..., None]  # pad texture
    cv2.rectangle(img, (0, 0), (n - 1, int(0.15 * n)), (120, 110, 100), -1)  # table edge
    pts = [(rng.uniform(0.2, 0.8) * n, rng.uniform(0.2, 0.8) * n)]
    for _ in range(12):
        step = rng.uniform(0.05, 0.12) * n
        a = rng.uniform(0, 2 * np.pi)
        pts.append((np.clip(pts[-1][0] + step * np.cos(a), 0, n - 1), np.clip(pts[-1][1] + step * np.sin(a), 0, n - 1)))
    colour = tuple(float(x) for x in rng.uniform(60, 230, size=3))
    cv2.polylines(img, [np.array(pts, np.int32)], False, colour, max(2, n // 60), cv2.LINE_AA)
    for k in range(2):
        x0 = int(rng.uniform(0.1, 0.7) * n)
        y0 = int(rng.uniform(0.1, 0.7) * n)
        cv2.rectangle(img, (x0, y0), (x0 + n // 6, y0 + n // 10), (170, 172, 175), -1)
        cv2.rectangle(img, (x0 + n // 24, y0 + n // 10), (x0 + n // 8, y0 + n // 5), (60, 62, 66), -1)
    img += rng.normal(0, 2.5, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
