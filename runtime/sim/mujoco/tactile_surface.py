"""What the pad's depth camera cannot see: the object's surface texture and the gel's shear.

The MuJoCo pad camera (:mod:`.scene`) sees the contact geometry only: smooth capsules for a
rod, a smooth flex for a hem. A GelSight image shows two more things, made here from the
physical state for :func:`~vitac.runtime.sim.mujoco.tactile_optics.render_gelsight`:

- **Relief** ``t(u, v)`` [m], the preset's texture pressed into the gel: the patterns of
  the geometric engine's imprint (:func:`vitac.runtime.sim.render_tactile.texture_pattern`:
  flat weave, braid, twist, terry, microfibre, plain weave) laid on the object in material
  coordinates, so that it moves with the material as the object slides through the
  fingers. A contact pixel's coordinates are ``s``, the arc length from the held end *at
  rest* (vertex ``k`` of the traced polyline at ``k ds``, interpolated along the closest
  segment: stretch does not shift the texture against the material) and ``c``, the signed
  distance from the traced centre line (positive on the left of the direction of increasing
  ``s`` seen from the camera). The relief's standard deviation is ``A_t = k_t *
  texture_contrast`` (``MujocoConfig.texture_relief_per_contrast_m``, 0.1 mm: 20-40 um on
  the presets, the rope's twist deepest and the microfibre shallowest; strands and weaves
  stand 0.1-0.3 mm proud, and the press flattens them into the gel). A chosen figure, not
  a measured one: no GelSight frames of these objects are at hand to fit it.
- **Shear** ``s(u, v)`` [px], the gel surface dragged by friction. The tangential force
  ``F_t`` the object exerts on the sensing pad (the sum of MuJoCo's contact forces, in the
  camera plane) over the contact area ``A`` of a gel layer of thickness ``t_g`` and shear
  modulus ``G`` displaces its surface by ``delta = F_t t_g / (G A)`` (simple shear), at most
  ``max_gel_shear_m``. The field is ``delta`` at the middle of the contact and falls off
  around it as the contact mask blurred by a Gaussian of ``sigma = t_g`` (an elastic layer
  spreads a surface load over about its thickness), normalised to 1 at its peak. The
  markers move with it; the shading does not (:mod:`.tactile_optics`, step 5).

Pure numpy and OpenCV; the MuJoCo state is read by the caller
(:meth:`~vitac.runtime.sim.mujoco.env.MujocoEnvironment.render_tactile`).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import zlib

import cv2
import numpy as np

from vitac.runtime.errors import InputError
from vitac.runtime.sim.objects import ObjectPreset
from vitac.runtime.sim.render_tactile import texture_pattern

__all__ = ["PadCamera", "relief_strip", "material_coordinates", "relief_map",
           "shear_field"]

#: Samples of the material strip per texture period [-].
SAMPLES_PER_PERIOD = 6


@dataclasses.dataclass(frozen=True)
class PadCamera:
    """An orthographic depth camera: pixel ``(row, col)`` at depth ``d`` is the camera-frame point
    ``x = (col - (W - 1) / 2) p``, ``y = ((H - 1) / 2 - row) p``, ``z = -d`` (MuJoCo's camera
    frame: ``x`` right, ``y`` up, looking along ``-z``; row 0 at the top).

    Attributes:
        position_m: camera origin in the world (3,) [m].
        rotation: (3, 3) camera axes in the world as columns (MuJoCo ``cam_xmat``).
        pixel_m: pixel size [m].
        shape: image ``(H, W)`` [px].
    """

    position_m: np.ndarray
    rotation: np.ndarray
    pixel_m: float
    shape: tuple[int, int]

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """``transform_world_to_camera`` applied to (N, 3) points [m]."""
        return (np.asarray(points_world, float) - self.position_m) @ self.rotation

    def pixel_points(self, rows: np.ndarray, cols: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """(n, 3) camera-frame points [m] of pixels ``(rows, cols)`` at ``depth_m``."""
        H, W = self.shape
        p = self.pixel_m
        return np.stack([(cols - (W - 1) / 2.0) * p, ((H - 1) / 2.0 - rows) * p, -depth_m], axis=-1)


def relief_strip(preset: ObjectPreset, across_half_m: float) -> tuple[np.ndarray, float]:
    """The preset's texture over its whole surface, unit std float32 (rows, cols), and its pitch [m].

    Column ``j`` is arc length ``j * pitch`` from the held end (0 to ``L``), row ``i`` the
    across coordinate ``c = i * pitch - across_half_m``. Deterministic per preset (the
    random textures are seeded by the CRC of its name); cached, read-only.
    """
    return _relief_strip(preset.model_dump_json(), round(float(across_half_m), 6))


@functools.lru_cache(maxsize=12)
def _relief_strip(preset_json: str, across_half_m: float) -> tuple[np.ndarray, float]:
    preset = ObjectPreset.model_validate_json(preset_json)
    pitch = preset.texture_period_m / SAMPLES_PER_PERIOD
    n_cols = int(math.ceil(preset.length_m / pitch)) + 2
    n_rows = int(math.ceil(2.0 * across_half_m / pitch)) + 2
    rng = np.random.default_rng(zlib.crc32(preset.name.encode()))
    x = np.arange(n_cols, dtype=np.float32)[None, :]
    y = (np.arange(n_rows, dtype=np.float32) - (n_rows - 1) / 2.0)[:, None]
    tex = texture_pattern(preset, x, y, float(SAMPLES_PER_PERIOD), rng, (n_rows, n_cols))
    tex = tex - np.float32(tex.mean())
    tex /= np.float32(max(float(tex.std()), 1e-6))
    tex = np.ascontiguousarray(tex, dtype=np.float32)
    tex.setflags(write=False)
    return tex, pitch


def material_coordinates(points: np.ndarray, polyline: np.ndarray, rest_arc_m: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Material coordinates ``(s, c)`` [m] of (n, 3) camera-frame points on the object (module docstring).

    Args:
        points: (n, 3) points in the camera frame [m].
        polyline: (N, 3) the traced centre line in the camera frame [m], vertex 0 the held end.
        rest_arc_m: (N,) each vertex's arc length at rest [m].

    Raises:
        InputError: fewer than two vertices, or ``rest_arc_m`` of another length.
    """
    poly = np.asarray(polyline, float)
    arc = np.asarray(rest_arc_m, float)
    if poly.ndim != 2 or poly.shape[0] < 2 or poly.shape[1] != 3:
        raise InputError("polyline", "(N >= 2, 3) vertices [m]", f"shape {poly.shape}")
    if arc.shape != (poly.shape[0],):
        raise InputError("rest_arc_m", f"({poly.shape[0]},) arc lengths [m]", f"shape {arc.shape}")
    x = np.asarray(points, float)
    a, ab = poly[:-1], poly[1:] - poly[:-1]                         # (S, 3)
    ax = x[:, None, :] - a[None, :, :]                               # (n, S, 3)
    t = np.clip(np.einsum("nsk,sk->ns", ax, ab) / np.maximum(np.einsum("sk,sk->s", ab, ab), 1e-18), 0.0, 1.0)
    off = ax - t[..., None] * ab[None]                               # point minus its foot on each segment
    i = np.argmin(np.einsum("nsk,nsk->ns", off, off), axis=1)
    rows = np.arange(x.shape[0])
    ti, oi, abi = t[rows, i], off[rows, i], ab[i]
    s = arc[i] + ti * (arc[i + 1] - arc[i])
    cross_z = abi[:, 0] * oi[:, 1] - abi[:, 1] * oi[:, 0]            # seen from the camera (+z toward it)
    c = np.sign(cross_z) * np.linalg.norm(oi, axis=1)
    return s, c


def relief_map(depth_m: np.ndarray, camera: PadCamera, gel_surface_distance_m: float, polyline_world: np.ndarray,
               rest_arc_m: np.ndarray, preset: ObjectPreset, amplitude_m: float) -> np.ndarray:
    """The object's relief ``t`` (H, W) float32 [m] on the pixels it may press (module docstring).

    Pixels farther than ``gel_surface_distance_m + 4 amplitude_m`` (which no relief brings
    into the gel) and those that see nothing get 0.
    """
    d = np.asarray(depth_m)
    out = np.zeros(camera.shape, np.float32)
    if amplitude_m <= 0:
        return out
    rows, cols = np.nonzero(d < gel_surface_distance_m + 4.0 * amplitude_m)
    if rows.size == 0:
        return out
    pts = camera.pixel_points(rows.astype(float), cols.astype(float), d[rows, cols].astype(float))
    poly = camera.to_camera(polyline_world)
    # segments near the pad only: a fold of the heap elsewhere is not what the pad touches
    reach = 0.75 * camera.pixel_m * max(camera.shape) + 0.01
    near = np.flatnonzero((np.abs(poly[:, 0]) < reach) & (np.abs(poly[:, 1]) < reach)
                          & (np.abs(poly[:, 2]) < reach + 0.02))
    if near.size == 0:
        return out
    lo, hi = max(0, int(near.min()) - 1), min(poly.shape[0], int(near.max()) + 2)
    s, c = material_coordinates(pts, poly[lo:hi], np.asarray(rest_arc_m, float)[lo:hi])
    across_half = camera.pixel_m * max(camera.shape)
    strip, pitch = relief_strip(preset, across_half)
    map_x = (s / pitch).astype(np.float32)[None, :]
    map_y = ((c + across_half) / pitch).astype(np.float32)[None, :]
    tex = cv2.remap(strip, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    out[rows, cols] = np.float32(amplitude_m) * tex[0]
    return out


def shear_field(force_camera_n: np.ndarray, contact: np.ndarray, pixel_m: float, gel_thickness_m: float,
                shear_modulus_pa: float, max_shear_m: float) -> np.ndarray | None:
    """The gel surface's tangential displacement ``(s_u, s_v)`` (H, W, 2) float32 [px] (module docstring).

    Args:
        force_camera_n: tangential force of the object on the pad in the camera frame,
            ``(F_x, F_y)`` [N] (``x`` = image right, ``y`` = image up).
        contact: (H, W) bool, the pixels the object presses.
        pixel_m, gel_thickness_m, shear_modulus_pa, max_shear_m: as named [m], [Pa].

    Returns:
        None where there is no contact or no force (the markers at rest).
    """
    f = np.asarray(force_camera_n, float)[:2]
    mask = np.asarray(contact, bool)
    n_px = int(mask.sum())
    if n_px == 0 or not np.any(f):
        return None
    area = n_px * pixel_m * pixel_m
    delta = f * gel_thickness_m / (shear_modulus_pa * area)          # [m], camera x / y
    norm = float(np.linalg.norm(delta))
    if norm > max_shear_m:
        delta *= max_shear_m / norm
    spread = _blurred(mask, max(gel_thickness_m / pixel_m, 0.5))
    spread /= np.float32(max(float(spread.max()), 1e-6))
    field = np.empty(mask.shape + (2,), np.float32)
    field[..., 0] = spread * np.float32(delta[0] / pixel_m)           # image u = camera x
    field[..., 1] = spread * np.float32(-delta[1] / pixel_m)          # image v (rows, down) = -camera y
    return field


def _blurred(mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """``G_sigma * mask`` float32, computed at a scale where sigma is about 4 px (a 2 mm sigma is
    40 px at 480 px: blurring the full image would cost tens of ms; the field is smooth)."""
    H, W = mask.shape
    f = max(1, int(sigma_px // 4))
    m = mask.astype(np.float32)
    if f > 1:
        m = cv2.resize(m, (max(1, W // f), max(1, H // f)), interpolation=cv2.INTER_AREA)
    sigma = sigma_px / f
    k = 2 * int(math.ceil(3.0 * sigma)) + 1
    out = cv2.GaussianBlur(m, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    if f > 1:
        out = cv2.resize(out, (W, H), interpolation=cv2.INTER_LINEAR)
    return out
