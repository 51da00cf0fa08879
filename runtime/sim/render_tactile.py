"""GelSight-like tactile renderer: illuminated gel, dot markers, the object's textured imprint.

The image is the sensing region of :class:`~vitac.runtime.tactile.TactilePad` (``u`` along
the object through the fingers, ``v`` toward the finger opening). It is composed of:

- the gel: a smooth illumination gradient from three coloured side LEDs (red from the left,
  green from the top, blue from the right) with vignetting, like a GelSight Wedge, and
  optional dark dot markers on a square grid;
- the imprint, *added* to the gel where the object presses it (so markers and illumination
  show through, as on a real sensor): a band of the object's width along the object's
  centre line at the true offset and angle, shaded like GelSight normals (the band's sides
  lit by the red and blue LEDs, the crest brightest) and modulated by the preset's texture
  (flat weave, braid, twisted strands, terry loops, microfibre, plain weave), which moves
  with the material as it slides; the band ends at the free end. For a 2D hem the fabric
  continues from the hem toward the finger opening as a faint textured sheet;
- seeded pixel noise (:class:`~vitac.runtime.sim.noise.NoiseBank`), applied to the gel
  (a bank of noisy gel frames, one picked per frame): the imprint, being added to the gel,
  carries the gel's noise.

The imprint texture of a preset is a strip covering the whole object (columns = arc length
at the pad's ``p2m``), built once per (preset, image size) and cached; each frame is one
``cv2.warpAffine`` of that strip and one saturating add onto a pre-noised gel frame, so a
480x480 frame costs well under a millisecond.
"""
from __future__ import annotations

import functools
import math
import zlib

import cv2
import numpy as np

from vitac.runtime.sim.mechanics import Band
from vitac.runtime.sim.noise import NoiseBank
from vitac.runtime.sim.objects import ObjectPreset
from vitac.runtime.tactile import TactilePad

__all__ = ["TactileRenderer", "gel_background", "imprint_strip", "texture_pattern", "IMPRINT_GAIN"]

#: peak brightness added by the imprint's crest [grey levels].
IMPRINT_GAIN = 110.0
#: brightness added by the fabric sheet of a 2D hem [grey levels] (well below contact thresholds).
FABRIC_GAIN = 6.0


def gel_background(width_px: int, height_px: int, markers: bool, marker_spacing_px: float,
                   marker_radius_px: float) -> np.ndarray:
    """The untouched gel, RGB uint8 (H, W, 3): LED gradient, vignetting and dot markers."""
    v, u = np.mgrid[0:height_px, 0:width_px].astype(np.float32)
    x = (u + 0.5) / width_px
    y = (v + 0.5) / height_px
    r2 = (x - 0.5) ** 2 + (y - 0.5) ** 2
    vignette = 1.0 - 0.6 * r2
    red = (62.0 + 48.0 * (1.0 - x)) * vignette
    green = (66.0 + 40.0 * (1.0 - y)) * vignette
    blue = (78.0 + 44.0 * x) * vignette
    img = np.stack([red, green, blue], axis=-1)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if markers and marker_radius_px >= 0.5:
        colour = (28, 28, 32)
        r = max(1, int(round(marker_radius_px)))
        n_u = int(width_px // marker_spacing_px) + 1
        n_v = int(height_px // marker_spacing_px) + 1
        off_u = (width_px - (n_u - 1) * marker_spacing_px) / 2.0
        off_v = (height_px - (n_v - 1) * marker_spacing_px) / 2.0
        for i in range(n_u):
            for j in range(n_v):
                c = (int(round(off_u + i * marker_spacing_px)), int(round(off_v + j * marker_spacing_px)))
                cv2.circle(out, c, r, colour, -1, cv2.LINE_AA)
    return out


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """Gaussian-filtered white noise (float32) normalised to unit std."""
    n = rng.normal(0.0, 1.0, shape).astype(np.float32)
    if sigma >= 0.3:
        k = 2 * int(math.ceil(3 * sigma)) + 1
        n = cv2.GaussianBlur(n, (k, k), sigma)
    s = float(n.std())
    return n / s if s > 0 else n


def texture_pattern(preset: ObjectPreset, x: np.ndarray, y: np.ndarray, period_px: float,
             rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """The preset's texture in [-1, 1] on a grid; ``x`` along the object, ``y`` across [px].

    Shared by this engine's imprint strip and the MuJoCo engine's surface relief
    (:mod:`vitac.runtime.sim.mujoco.tactile_surface`); ``rng`` and ``shape`` feed the
    random textures (terry, microfibre), which are drawn on the whole ``shape`` grid.
    """
    p = max(period_px, 1.5)
    two_pi = 2.0 * math.pi
    name = preset.texture
    if name == "flat_weave":  # herringbone twill of a flat lace
        zig = np.abs(np.mod(y, 2 * p) - p)
        t = np.sin(two_pi * (x + zig) / p)
    elif name == "braid":  # chevrons of a braided sleeve
        t = np.sin(two_pi * (x + 0.9 * np.abs(y)) / p)
    elif name == "twist":  # twisted strands with dark grooves
        t = 2.0 * (0.5 + 0.5 * np.sin(two_pi * (x + 1.6 * y) / p)) ** 3 - 1.0
    elif name == "terry":  # terry loops: blobs of filtered noise
        t = np.tanh(1.5 * _smooth_noise(rng, shape, p / 3.0))
    elif name == "microfibre":  # fine, low-contrast fuzz
        t = np.tanh(_smooth_noise(rng, shape, p / 4.0))
    else:  # plain weave
        t = np.sin(two_pi * x / p) * np.sin(two_pi * y / p)
    return np.clip(t, -1.0, 1.0).astype(np.float32)


def imprint_strip(preset: ObjectPreset, p2m: float, fabric_rows: int) -> tuple[np.ndarray, int]:
    """The additive imprint of the whole object, uint8 (rows, L * p2m + 1, 3), and the band rows.

    Columns are arc length from ``p_0`` (column ``j`` = arc ``j / p2m``); rows ``0..wb-1``
    are the band across its width (row ``(wb - 1) / 2`` on the centre line); for a 2D hem
    the next ``fabric_rows`` rows are the fabric sheet on the finger-opening side.
    Deterministic per preset (its texture seed is the CRC of its name); cached, read-only.
    """
    return _imprint_strip(preset.model_dump_json(), float(p2m), int(fabric_rows))


@functools.lru_cache(maxsize=12)
def _imprint_strip(preset_json: str, p2m: float, fabric_rows: int) -> tuple[np.ndarray, int]:
    preset = ObjectPreset.model_validate_json(preset_json)
    rng = np.random.default_rng(zlib.crc32(preset.name.encode()))
    wb = max(3, int(round(preset.width_m * p2m)))
    n_cols = int(math.ceil(preset.length_m * p2m)) + 1
    period = preset.texture_period_m * p2m
    y_band = (np.arange(wb, dtype=np.float32) - (wb - 1) / 2.0)[:, None]
    x = np.arange(n_cols, dtype=np.float32)[None, :]
    yn = np.clip(y_band / (wb / 2.0), -1.0, 1.0)
    if preset.kind == "1d" and preset.texture != "flat_weave":
        height = np.sqrt(np.clip(1.0 - yn ** 2, 0.0, 1.0))  # round section pressed into the gel
        slope = np.clip(-yn / np.maximum(height, 0.25), -2.0, 2.0)
    else:  # flat lace or folded hem: flat top, rounded sides
        height = np.clip(1.0 - yn ** 8, 0.0, 1.0)
        slope = np.clip(8.0 * yn ** 7, -2.0, 2.0) * -1.0
    tex = texture_pattern(preset, x, y_band, period, rng, (wb, n_cols))
    shade = height * (1.0 + preset.texture_contrast * tex)
    red = IMPRINT_GAIN * shade + 22.0 * np.clip(-slope, 0.0, 2.0) * height
    green = IMPRINT_GAIN * shade
    blue = IMPRINT_GAIN * shade + 22.0 * np.clip(slope, 0.0, 2.0) * height
    band = np.stack([red, green, blue], axis=-1)
    parts = [np.clip(np.rint(band), 0, 255).astype(np.uint8)]
    if preset.kind == "2d" and fabric_rows > 0:
        # the faint fabric sheet is drawn at a quarter of the resolution and upsampled (cheap)
        rows_c, cols_c = max(2, fabric_rows // 4), max(2, n_cols // 4)
        y_f = np.arange(rows_c, dtype=np.float32)[:, None]
        x_f = np.arange(cols_c, dtype=np.float32)[None, :]
        tex_f = texture_pattern(preset, x_f, y_f, period / 4.0, rng, (rows_c, cols_c))
        fade = np.clip(1.0 - y_f / rows_c, 0.0, 1.0)
        sheet = np.clip(np.rint(FABRIC_GAIN * fade * (1.0 + 0.5 * tex_f)), 0, 255).astype(np.uint8)
        sheet = cv2.resize(sheet, (n_cols, fabric_rows), interpolation=cv2.INTER_LINEAR)
        parts.append(np.repeat(sheet[..., None], 3, axis=-1))
    strip = np.ascontiguousarray(np.concatenate(parts, axis=0))
    strip.setflags(write=False)
    return strip, wb


class TactileRenderer:
    """Renders the GelSight-like image of one object on one pad.

    Args:
        preset: the object.
        pad: the sensing region and image size.
        markers: draw dot markers.
        marker_spacing_m, marker_radius_m: marker grid spacing and dot radius [m].
        noise_std: pixel noise std [grey levels].
        noise_bank_size: pre-drawn noise frames.
        seed: seed of the noise bank (frames are picked per step by the caller's key).
    """

    def __init__(self, preset: ObjectPreset, pad: TactilePad, *, markers: bool = True,
                 marker_spacing_m: float = 0.002, marker_radius_m: float = 0.00022,
                 noise_std: float = 2.5, noise_bank_size: int = 8, seed: int = 0):
        self.preset, self.pad = preset, pad
        self.width_px, self.height_px = pad.image_width_px, pad.image_height_px
        p2m = pad.p2m
        self.background = gel_background(self.width_px, self.height_px, markers, marker_spacing_m * p2m,
                                         marker_radius_m * p2m)
        self.background.setflags(write=False)
        fabric_rows = int(math.ceil(1.2 * max(self.width_px, self.height_px)))
        self.strip, self.band_rows = imprint_strip(preset, float(p2m), fabric_rows)
        noise = NoiseBank.shared((self.height_px, self.width_px, 3), noise_std, noise_bank_size, seed)
        self._noisy_backgrounds = noise.noisy_copies(self.background)

    def affine(self, band: Band) -> np.ndarray:
        """(2, 3) map from strip pixels ``(column = arc, row)`` to image pixels for ``band``."""
        p2m = self.pad.p2m
        f = np.asarray(band.direction, dtype=float)
        n = band.normal
        centre = self.pad.centre_px
        point_px = np.asarray(band.point, dtype=float) * p2m + centre
        arc_px = band.arc_at_point * p2m
        b = point_px - arc_px * f - ((self.band_rows - 1) / 2.0) * n
        return np.array([[f[0], n[0], b[0]], [f[1], n[1], b[1]]])

    def render(self, band: Band | None, key: int) -> np.ndarray:
        """The tactile image RGB uint8 (H, W, 3) with ``band`` imprinted (None = no contact).

        ``key`` picks the noise frame (a hash of seed and sim step, for determinism).
        """
        gel = self._noisy_backgrounds[key % len(self._noisy_backgrounds)]
        if band is None:
            return gel.copy()
        imprint = cv2.warpAffine(self.strip, self.affine(band), (self.width_px, self.height_px),
                                 flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return cv2.add(gel, imprint)

    def reference(self) -> np.ndarray:
        """A frame of the untouched gel (no contact), noise frame 0: a reference for extractors."""
        return self._noisy_backgrounds[0].copy()
