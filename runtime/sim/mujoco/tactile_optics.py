"""GelSight-like optical tactile model: a depth map of the contact inside the pad -> an RGB tactile image.

The MuJoCo engine renders a depth camera placed in the finger pad behind the gel, looking
at the contact; :func:`render_gelsight` turns its depth map into the image a GelSight-type
sensor would show, so that contact extraction (:mod:`vitac.runtime.contact`, paper section
IV-C) runs on it unchanged. The method follows the optical models of Taxim (Si & Yuan,
"Taxim: An Example-based Simulation Model for GelSight Tactile Sensors", RA-L 2022) and
TACTO (Wang et al., "TACTO: A Fast, Flexible, and Open-source Simulator for High-resolution
Vision-based Tactile Sensors", RA-L 2022):

1. **Indentation** from depth ``d(u, v)`` [m] (distance along the optical axis from the
   camera to the nearest object surface; ``+inf`` where nothing is seen):
   ``h = clip(D - d + t, 0, h_max)`` with ``D`` the distance of the gel's outer surface
   from the camera (``gel_surface_distance_m``), ``h_max`` the deepest indentation the gel
   takes (``max_indentation_m``) and ``t(u, v)`` the relief of the object's surface (weave,
   braid, strands) that a contact-geometry depth camera does not see: the caller's
   ``relief_m`` (moving with the material), else a seeded random relief of std
   ``relief_amplitude_m`` and correlation length ``relief_period_m / 4``, fixed on the pad.
   ``h > 0`` is the gel surface pushed toward the camera. The relief is what makes the flat
   middle of a wide contact visible: a smooth flat indenter changes no normal there.
2. **Elastomer**: the gel does not follow the object's edge sharply; it spreads the
   deformation around the contact and low-passes it (Taxim approximates this with a
   pyramid of Gaussian kernels): ``h_1 = max(h, G_{sigma_s} * h)`` (inside the contact
   the gel keeps the object's shape, around it a skirt), ``h_g = G_{sigma_c} * h_1``.
3. **Normals** from the height-map gradients (Sobel, slopes in [m/m]):
   ``n = (-dh_g/du, -dh_g/dv, 1) / sqrt(1 + |grad h_g|^2)`` in the camera frame
   (``u`` right, ``v`` down, ``z`` toward the camera).
4. **Shading** per LED ``i`` (direction ``L_i`` toward the light, grazing elevation,
   colour ``c_i``, a brightness falloff ``A_i(u, v)`` away from its side of the pad and a
   vignette ``V(u, v)``), Phong's model as TACTO's renderer lights the gel:
   ``I = V * (a + sum_i A_i c_i (k_d max(n . L_i, 0) + k_s max(R_i . z, 0)^alpha))``,
   ``R_i = 2 (n . L_i) n - L_i`` (the camera looks along ``-z``: orthographic, as an
   orthographic MuJoCo camera renders). Taxim replaces this sum by a per-pixel polynomial
   lookup of the gradient measured on a real sensor; with no calibration data at hand the
   analytic model is used, its parameters set to look like a GelSight Mini (red, green
   and blue light from three sides of the pad).
5. **Markers**: dark dots on a square grid painted on the gel, displaced by the shear
   field ``s(u, v)`` [px] (the tangential motion of the gel surface dragged by the
   object): a pixel ``x`` shows marker paint where its rest position ``x - s(x)`` lies
   within a dot (first order in the gradient of ``s``; exact for uniform shear). The
   shading under the markers is unchanged: shear moves markers, not light.
6. **Noise**: one frame of a seeded bank of Gaussian pixel noise
   (:class:`~vitac.runtime.sim.noise.NoiseBank`), picked by ``frame``.

The no-contact image (frame 0) is the reference for contact extraction
(:meth:`GelSightRenderer.reference`); pixels the deformation does not reach are bitwise the
reference's. Not modelled: shadows (Taxim's shadow table), markers moved by the gel's bulge,
perspective (use an orthographic camera). See docs/tactile-optics.md.
"""
from __future__ import annotations

import functools
import math
from typing import Annotated

import cv2
import numpy as np
from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import InputError, describe_array
from vitac.runtime.sim.noise import NoiseBank

__all__ = ["LED", "GelSightOptics", "GelSightRenderer", "render_gelsight", "reference_image", "GELSIGHT_MINI_LEDS"]

Colour = tuple[Annotated[float, Field(ge=0, le=255)], ...]         # RGB [grey levels]
LightColour = tuple[Annotated[float, Field(ge=0, le=1024)], ...]   # RGB [grey levels at unit irradiance]


class LED(ConfigModel):
    """One light of the sensor.

    Attributes:
        azimuth_deg: direction toward the light in the image plane, from ``+u`` toward ``+v``
            [deg] (180 = the light is on the left side of the image, 270 = on the top).
        elevation_deg: angle of the light above the gel plane [deg]; GelSight LEDs are grazing.
        colour_rgb: the light's colour on a white surface lit head-on [grey levels].
        falloff: relative brightness lost across the pad from the LED's side to the far side [-].
    """

    azimuth_deg: float = Field(ge=-360, le=360)
    elevation_deg: float = Field(gt=0, le=90)
    colour_rgb: LightColour = Field(min_length=3, max_length=3)
    falloff: float = Field(0.5, ge=0, lt=1)

    @property
    def direction(self) -> np.ndarray:
        """Unit vector toward the light ``(L_u, L_v, L_z)`` in the camera frame [-]."""
        a, e = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


#: A GelSight Mini look: red from the left, green from the top, blue from the right, all grazing.
GELSIGHT_MINI_LEDS: tuple[LED, ...] = (
    LED(azimuth_deg=180.0, elevation_deg=12.0, colour_rgb=(360.0, 50.0, 40.0)),
    LED(azimuth_deg=270.0, elevation_deg=12.0, colour_rgb=(40.0, 330.0, 70.0)),
    LED(azimuth_deg=0.0, elevation_deg=12.0, colour_rgb=(40.0, 70.0, 370.0)),
)


class GelSightOptics(ConfigModel):
    """The optics of a GelSight-type pad seen by a depth camera behind its gel (module docstring).

    Attributes:
        pad_width_m: width of the sensing region the image spans along ``u`` [m]; the pixel
            size is ``pad_width_m / W`` (square pixels).
        gel_thickness_m: thickness of the elastomer [m].
        gel_surface_distance_m: distance from the camera to the gel's outer (contact)
            surface along the optical axis, ``D`` [m]; larger than the gel thickness.
        max_indentation_m: the deepest indentation the gel takes, ``h_max`` [m]; less than
            the gel thickness.
        spread_sigma_m: Gaussian spread of the deformation around the contact, ``sigma_s`` [m].
        smooth_sigma_m: Gaussian low-pass of the gel surface, ``sigma_c`` [m] (0 disables it).
        relief_amplitude_m: std of the default surface relief of the object ``t`` [m] (0: smooth).
        relief_period_m: its typical period [m] (correlation length a quarter of it, at least 0.7 px).
        leds: the lights.
        ambient_rgb: light reaching the gel from no LED in particular, ``a`` [grey levels].
        diffuse: Lambertian reflectance of the gel's coating, ``k_d`` [-].
        specular: Phong specular reflectance, ``k_s`` [-].
        shininess: Phong exponent ``alpha`` (an integer: deterministic to the bit) [-].
        vignette: brightness lost at the corners relative to the centre [-].
        marker_pitch_m: marker grid spacing [m]; 0 draws no markers.
        marker_radius_m: marker dot radius [m].
        marker_rgb: marker paint colour [grey levels].
        marker_opacity: how much of the light the paint replaces [-].
        noise_std: pixel noise standard deviation [grey levels]; 0 disables noise.
        noise_frames: noise frames in the bank; ``frame`` picks one modulo this.
        noise_seed: seed of the noise bank.
    """

    pad_width_m: float = Field(0.024, gt=0, le=0.2)
    gel_thickness_m: float = Field(0.002, gt=0, le=0.02)
    gel_surface_distance_m: float = Field(0.006, gt=0, le=0.1)
    max_indentation_m: float = Field(0.0012, gt=0, le=0.02)
    spread_sigma_m: float = Field(0.0004, ge=0, le=0.01)
    smooth_sigma_m: float = Field(0.0001, ge=0, le=0.01)
    relief_amplitude_m: float = Field(0.000015, ge=0, le=0.001)
    relief_period_m: float = Field(0.0005, gt=0, le=0.02)
    leds: tuple[LED, ...] = Field(GELSIGHT_MINI_LEDS, min_length=1, max_length=8)
    ambient_rgb: Colour = Field((30.0, 32.0, 38.0), min_length=3, max_length=3)
    diffuse: float = Field(1.0, ge=0, le=4)
    specular: float = Field(0.5, ge=0, le=4)
    shininess: int = Field(12, ge=1, le=256)
    vignette: float = Field(0.3, ge=0, lt=1)
    marker_pitch_m: float = Field(0.002, ge=0, le=0.05)
    marker_radius_m: float = Field(0.00025, ge=0, le=0.01)
    marker_rgb: Colour = Field((22.0, 22.0, 26.0), min_length=3, max_length=3)
    marker_opacity: float = Field(0.85, ge=0, le=1)
    noise_std: float = Field(2.0, ge=0, le=50)
    noise_frames: int = Field(8, ge=1, le=64)
    noise_seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _geometry(self) -> "GelSightOptics":
        if self.max_indentation_m >= self.gel_thickness_m:
            raise ValueError(f"max_indentation_m ({self.max_indentation_m}) must be less than gel_thickness_m "
                             f"({self.gel_thickness_m}): the gel cannot be pressed through")
        if self.gel_surface_distance_m <= self.gel_thickness_m:
            raise ValueError(f"gel_surface_distance_m ({self.gel_surface_distance_m}) must exceed gel_thickness_m "
                             f"({self.gel_thickness_m}): the camera sits behind the gel")
        if self.marker_pitch_m > 0 and self.marker_pitch_m <= 2 * self.marker_radius_m:
            raise ValueError(f"marker_pitch_m ({self.marker_pitch_m}) must exceed the dot diameter "
                             f"(2 x marker_radius_m = {2 * self.marker_radius_m})")
        return self


def _real_array(name: str, x: object, shape: tuple[int, ...], what: str, finite: bool = True) -> np.ndarray:
    """``x`` as float32 after checking it is a real array of ``shape`` (and finite).

    Raises:
        InputError: naming ``name``, the expected and the actual dtype/shape or values.
    """
    if not isinstance(x, np.ndarray) or x.shape != shape or x.dtype.kind not in "fiu":
        raise InputError(name, f"real {shape} {what}", describe_array(x))
    if finite and not bool(np.isfinite(x).all()):
        raise InputError(name, f"finite {what}", f"{int((~np.isfinite(x)).sum())} non-finite values")
    return x.astype(np.float32, copy=False)


def _odd_kernel(sigma_px: float) -> int:
    return 2 * int(math.ceil(3.0 * sigma_px)) + 1


def _int_power(x: np.ndarray, n: int) -> np.ndarray:
    """``x ** n`` for an integer ``n >= 1`` by squaring: multiplications only, so bitwise the same on any
    array layout (numpy's SIMD ``power`` may differ by an ulp between a frame and a crop of it)."""
    out, base = None, x
    while n:
        if n & 1:
            out = base if out is None else out * base
        n >>= 1
        if n:
            base = base * base
    return out


class GelSightRenderer:
    """The optics of one pad at one image size, built once (maps, reference, noise bank), then rendered per frame.

    Args:
        config: the optics.
        height_px, width_px: image size ``(H, W)`` [px].
    """

    def __init__(self, config: GelSightOptics, height_px: int, width_px: int):
        if height_px < 4 or width_px < 4:
            raise InputError("image size", "at least 4 x 4 px", f"{height_px} x {width_px}")
        self.config = config.model_copy(deep=True)
        self.shape = (int(height_px), int(width_px))
        cfg, (h, w) = self.config, self.shape
        self.pixel_m = cfg.pad_width_m / w
        self.spread_px = cfg.spread_sigma_m / self.pixel_m
        self.smooth_px = cfg.smooth_sigma_m / self.pixel_m
        #: pixels the deformation can spread beyond the indented ones (Gaussian supports + Sobel).
        self.margin_px = (_odd_kernel(self.spread_px) // 2 if self.spread_px >= 0.3 else 0) + \
            (_odd_kernel(self.smooth_px) // 2 if self.smooth_px >= 0.3 else 0) + 2
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        self._u, self._v = u, v                                  # pixel-centre grids [px]
        x, y = (u + 0.5) / w - 0.5, (v + 0.5) / h - 0.5
        vig = (1.0 - cfg.vignette * (x * x + y * y) / 0.5).astype(np.float32)
        self._ambient = (vig[..., None] * np.asarray(cfg.ambient_rgb, np.float32)).astype(np.float32)
        self._light = np.empty((len(cfg.leds), 3), np.float32)   # (n_led, 3): L_i
        self._gain = []                                          # per LED (H, W, 3): V A_i c_i
        for i, led in enumerate(cfg.leds):
            self._light[i] = led.direction
            a = math.radians(led.azimuth_deg)
            toward = x * math.cos(a) + y * math.sin(a)             # +0.5 at the LED's side
            fall = 1.0 - led.falloff * np.clip(0.5 - toward, 0.0, 1.0)
            self._gain.append((vig * fall)[..., None] * np.asarray(led.colour_rgb, np.float32))
        self._relief = self._default_relief()                    # (H, W) t [m]
        self._paint = self._marker_alpha(u, v)                   # (H, W) marker coverage x opacity, at rest
        flat = self._shade(np.zeros(self.shape, np.float32), (slice(0, h), slice(0, w)))
        flat.setflags(write=False)
        self._flat = flat                                        # float (H, W, 3): the lit gel, no markers
        self._painted = self._to_uint8(self._blend_markers(flat.copy(), self._paint))   # uint8: the gel at rest
        self._painted.setflags(write=False)
        self._noise = NoiseBank.shared((h, w, 3), float(cfg.noise_std), int(cfg.noise_frames), int(cfg.noise_seed))

    # ------------------------------------------------------------------ building blocks
    def _marker_alpha(self, uq: np.ndarray, vq: np.ndarray) -> np.ndarray:
        """Marker paint coverage x opacity at rest positions ``(uq, vq)`` [px], float32 (H, W) in [0, 1].

        Centres on a grid of pitch ``p`` centred on the image; coverage ``clip(r + 0.5 - dist, 0, 1)``
        (a 1 px anti-aliasing ramp) to the nearest centre.
        """
        cfg, (h, w) = self.config, self.shape
        pitch, radius = cfg.marker_pitch_m / self.pixel_m, cfg.marker_radius_m / self.pixel_m
        if cfg.marker_pitch_m <= 0 or radius < 0.25 or cfg.marker_opacity <= 0:
            return np.zeros(self.shape, np.float32)
        d2 = None
        for q, size in ((uq, w), (vq, h)):
            n = int(size // pitch) + 1
            off = (size - 1 - (n - 1) * pitch) / 2.0
            k = np.clip(np.rint((q - off) / pitch), 0, n - 1)
            dq = q - (off + k * pitch)
            d2 = dq * dq if d2 is None else d2 + dq * dq
        cover = np.clip(radius + 0.5 - np.sqrt(d2), 0.0, 1.0)
        return (cfg.marker_opacity * cover).astype(np.float32)

    def _default_relief(self) -> np.ndarray:
        """Seeded band-limited random relief float32 (H, W) [m] of std ``relief_amplitude_m``."""
        cfg = self.config
        if cfg.relief_amplitude_m <= 0:
            return np.zeros(self.shape, np.float32)
        rng = np.random.default_rng([cfg.noise_seed, 0x7E11EF])
        t = rng.normal(0.0, 1.0, self.shape).astype(np.float32)
        sigma = max(0.25 * cfg.relief_period_m / self.pixel_m, 0.7)
        t = cv2.GaussianBlur(t, (_odd_kernel(sigma), _odd_kernel(sigma)), sigma, borderType=cv2.BORDER_REFLECT)
        t *= np.float32(cfg.relief_amplitude_m / max(float(t.std()), 1e-12))
        t.setflags(write=False)
        return t

    def _blend_markers(self, image: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """``(1 - alpha) I + alpha C_marker`` in place on float (h, w, 3)."""
        a = alpha[..., None]
        image *= 1.0 - a
        image += a * np.asarray(self.config.marker_rgb, np.float32)
        return image

    @staticmethod
    def _to_uint8(image: np.ndarray) -> np.ndarray:
        return np.clip(image + 0.5, 0.0, 255.0).astype(np.uint8)

    def _shade(self, height_m: np.ndarray, roi: tuple[slice, slice]) -> np.ndarray:
        """Phong shading float32 (h, w, 3) [grey levels] of the gel height map ``h_g`` [m] over ``roi``."""
        cfg = self.config
        scale = 1.0 / (8.0 * self.pixel_m)                       # Sobel 3x3 sums 8 x the slope per pixel
        gu = cv2.Sobel(height_m, cv2.CV_32F, 1, 0, ksize=3, scale=scale, borderType=cv2.BORDER_REPLICATE)
        gv = cv2.Sobel(height_m, cv2.CV_32F, 0, 1, ksize=3, scale=scale, borderType=cv2.BORDER_REPLICATE)
        inv_norm = 1.0 / np.sqrt(1.0 + gu * gu + gv * gv)        # n_z = 1 / |(-gu, -gv, 1)|
        out = self._ambient[roi].copy()
        for (lu, lv, lz), gain in zip(self._light, self._gain):
            ndl = (lz - lu * gu - lv * gv) * inv_norm             # n . L
            r_z = 2.0 * ndl * inv_norm - lz                        # (2 (n . L) n - L) . z
            np.maximum(r_z, 0.0, out=r_z)
            spec = _int_power(r_z, cfg.shininess)
            shade = cfg.diffuse * np.maximum(ndl, 0.0) + cfg.specular * spec
            out += shade[..., None] * gain[roi]
        return out

    def gel_height(self, indentation_m: np.ndarray) -> np.ndarray:
        """The gel surface ``h_g`` [m] from the object's indentation ``h`` [m] (step 2), float32, same shape."""
        h = np.ascontiguousarray(indentation_m, dtype=np.float32)
        if self.spread_px >= 0.3:
            k = _odd_kernel(self.spread_px)
            h = np.maximum(h, cv2.GaussianBlur(h, (k, k), self.spread_px, borderType=cv2.BORDER_REPLICATE))
        if self.smooth_px >= 0.3:
            k = _odd_kernel(self.smooth_px)
            h = cv2.GaussianBlur(h, (k, k), self.smooth_px, borderType=cv2.BORDER_REPLICATE)
        return h

    # ------------------------------------------------------------------ public
    def indentation(self, depth_m: np.ndarray, relief_m: np.ndarray | None = None) -> np.ndarray:
        """``h = clip(D - d + t, 0, h_max)`` [m], float32 (H, W), from a depth map (step 1).

        Args:
            depth_m: (H, W) depth [m] (see :meth:`render`).
            relief_m: optional (H, W) relief ``t`` of the object's surface [m]; None = the default.

        Raises:
            InputError: ``depth_m`` is not a real (H, W) array of this size, or holds NaN or
                negative depths (``+inf`` is allowed: nothing seen); ``relief_m`` likewise, or not finite.
        """
        d = _real_array("depth_m", depth_m, self.shape, "depth [m]", finite=False)
        if not bool((d >= 0).all()):                              # False for NaN too
            n_nan = int(np.isnan(d).sum())
            what = f"{n_nan} NaN pixels" if n_nan else f"negative depth (min {float(np.nanmin(d)):.4g} m)"
            raise InputError("depth_m", "depths >= 0 m, +inf where nothing is seen (no NaN)", what)
        cfg = self.config
        if relief_m is None:
            relief = self._relief
        else:
            relief = _real_array("relief_m", relief_m, self.shape, "relief [m]")
        h = np.float32(cfg.gel_surface_distance_m) - d
        h += relief
        np.clip(h, 0.0, cfg.max_indentation_m, out=h)
        return h

    def reference(self, frame: int = 0) -> np.ndarray:
        """The untouched gel, RGB uint8 (H, W, 3), noise frame ``frame``: the reference for contact extraction."""
        return self._noise.apply(self._painted, int(frame)).copy()

    def render(self, depth_m: np.ndarray, shear_px: np.ndarray | None = None, frame: int = 0,
               relief_m: np.ndarray | None = None) -> np.ndarray:
        """The tactile image RGB uint8 (H, W, 3) of a depth map (module docstring, steps 1-6).

        Args:
            depth_m: (H, W) distance from the camera to the object along the optical axis [m].
            shear_px: optional (H, W, 2) tangential displacement ``(s_u, s_v)`` of the gel
                surface [px]; None = markers at rest.
            frame: picks the noise frame (the sim step, say); frame 0 of a no-contact depth
                map is :meth:`reference`.
            relief_m: optional (H, W) surface relief of the object [m] (:meth:`indentation`).

        Raises:
            InputError: bad ``depth_m`` or ``relief_m`` (:meth:`indentation`) or ``shear_px``
                (wrong shape, not finite).
        """
        h_obj = self.indentation(depth_m, relief_m)
        if shear_px is not None:
            shear_px = _real_array("shear_px", shear_px, self.shape + (2,), "displacement [px]")
        rows, cols = np.flatnonzero(h_obj.any(axis=1)), np.flatnonzero(h_obj.any(axis=0))
        (H, W), m = self.shape, self.margin_px
        roi = None
        if rows.size:
            roi = (slice(max(0, rows[0] - m), min(H, rows[-1] + m + 1)),
                   slice(max(0, cols[0] - m), min(W, cols[-1] + m + 1)))
        if shear_px is None:
            out = self._painted.copy()
            if roi is not None:
                shaded = self._shade(self.gel_height(h_obj[roi]), roi)
                out[roi] = self._to_uint8(self._blend_markers(shaded, self._paint[roi]))
        else:
            lit = self._flat.copy()
            if roi is not None:
                lit[roi] = self._shade(self.gel_height(h_obj[roi]), roi)
            alpha = self._marker_alpha(self._u - shear_px[..., 0], self._v - shear_px[..., 1])
            out = self._to_uint8(self._blend_markers(lit, alpha))
        return self._noise.apply(out, int(frame))


@functools.lru_cache(maxsize=8)
def _renderer(config_json: str, height_px: int, width_px: int) -> GelSightRenderer:
    return GelSightRenderer(GelSightOptics.model_validate_json(config_json), height_px, width_px)


def _cached(config: GelSightOptics, shape: tuple[int, ...]) -> GelSightRenderer:
    if len(shape) != 2:
        raise InputError("depth_m", "real (H, W) depth [m]", f"shape {shape}")
    return _renderer(config.model_dump_json(), int(shape[0]), int(shape[1]))


def render_gelsight(depth_m: np.ndarray, config: GelSightOptics | None = None, shear_px: np.ndarray | None = None,
                    frame: int = 0, relief_m: np.ndarray | None = None) -> np.ndarray:
    """The GelSight-like image RGB uint8 (H, W, 3) of a depth map [m] (:meth:`GelSightRenderer.render`).

    Builds (and caches, per configuration and size) the :class:`GelSightRenderer`; a loop
    that renders many frames may hold one itself.

    Raises:
        InputError: ``depth_m`` not an (H, W) real array, NaN or negative depths; bad ``shear_px`` or ``relief_m``.
    """
    cfg = config if config is not None else GelSightOptics()
    return _cached(cfg, getattr(depth_m, "shape", ())).render(depth_m, shear_px, frame, relief_m)


def reference_image(height_px: int, width_px: int, config: GelSightOptics | None = None, frame: int = 0) -> np.ndarray:
    """The no-contact image RGB uint8 (H, W, 3): :func:`render_gelsight` of a depth map the object does not reach."""
    cfg = config if config is not None else GelSightOptics()
    return _cached(cfg, (height_px, width_px)).reference(frame)
