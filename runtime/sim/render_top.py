"""Top-camera renderer: a fixed top-down RGB view of the black pad, the object and both grippers.

A pinhole camera ``config.top_camera_height_m`` above the table, looking straight down at
``config.top_view_centre_m`` (constant lighting, as the paper keeps it, section V-A). Image
``u`` (right) runs along world ``-y`` (the nominal tracing direction), image ``v`` (down)
along world ``-x`` (toward the robot, at the image bottom). ``config.top_view_size_m`` of
the table fits the shorter image side; higher points are magnified away from the centre
(``pixel = c + f * (xy - xy_c) / (H - z)``), so a tail dangling below the gripper shows as
a short radial segment. Any image size works.

Drawn, back to front: the table and the black sponge pad (static), the crumpled heap of the
untraced part, the part hanging from the right fingers down to the heap, the taut segment
from ``p_0`` to the contact, the free end's tip (aglet, plug, towel corner: how a vision
policy sees how much remains), the arms' forearms, the grippers (oriented by their closing
axis, fingers at the commanded opening). Seeded pixel noise is in the background (a bank of
pre-noised table frames, one picked per frame: no per-pixel work at run time); the drawn
object and grippers are flat-shaded.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from vitac.runtime.sim.noise import NoiseBank
from vitac.runtime.sim.objects import ObjectPreset
from vitac.runtime.sim.sim_config import SimConfig

__all__ = ["TopScene", "TopRenderer"]

_TABLE = (138, 128, 112)
_PAD = (18, 18, 20)
_ARM = (92, 94, 100)
_GRIPPER = (178, 180, 186)
_FINGER = (240, 240, 240)
#: where each forearm comes from, world (x, y) [m] (roughly YuMi's shoulders)
_SHOULDER_XY = {"left": (0.05, 0.20), "right": (0.05, -0.20)}
_GRIPPER_BODY_M = (0.032, 0.060)  # (along the object, along the closing axis) [m]
_FINGER_M = (0.018, 0.008)


@dataclasses.dataclass(frozen=True)
class TopScene:
    """The geometry one top frame shows (world coordinates [m]).

    Attributes:
        preset: the object (colours, width).
        taut_xyz: (2, 3) the taut segment from ``p_0`` to the contact.
        hanging_xyz: (2, 3) from the contact down to where the object meets the pad (or to
            the free end dangling below the fingers).
        heap_xy: (N, 2) the untraced part lying on the pad, ending at the free end.
        free_end_xyz: (3,) the free end.
        tcp: arm -> ``transform_tcp_to_world`` (4, 4).
        gripper_openings: (2,) left, right [m].
    """

    preset: ObjectPreset
    taut_xyz: np.ndarray
    hanging_xyz: np.ndarray
    heap_xy: np.ndarray
    free_end_xyz: np.ndarray
    tcp: dict[str, np.ndarray]
    gripper_openings: np.ndarray


class TopRenderer:
    """Renders :class:`TopScene` frames at one image size.

    Args:
        config: simulator configuration (view, pad rectangle, noise).
        width_px, height_px: image size [px].
        seed: seed of the noise bank and the pad's sponge texture.
    """

    def __init__(self, config: SimConfig, width_px: int, height_px: int, seed: int = 0):
        self.width_px, self.height_px = int(width_px), int(height_px)
        self.scale = min(self.width_px, self.height_px) / config.top_view_size_m  # [px/m] at the table
        self.camera_height_m = float(config.top_camera_height_m)
        self.centre_xy = np.asarray(config.top_view_centre_m, dtype=float)
        self.centre_px = np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])
        self.background = self._background(config, seed)
        self.background.setflags(write=False)
        noise = NoiseBank.shared((self.height_px, self.width_px, 3), config.top_noise_std,
                                 config.noise_bank_size, seed + 1)
        self._noisy_backgrounds = noise.noisy_copies(self.background)
        # drawn with 4 fractional bits for sub-pixel placement
        self._shift = 4

    def world_to_pixel(self, p: np.ndarray) -> np.ndarray:
        """World points ``(..., 2)`` on the table or ``(..., 3)`` [m] -> pixels ``(..., 2)`` ``(u, v)`` [px]."""
        p = np.asarray(p, dtype=float)
        z = p[..., 2] if p.shape[-1] == 3 else 0.0
        k = self.scale * self.camera_height_m / np.maximum(self.camera_height_m - z, 0.05)
        u = self.centre_px[0] - (p[..., 1] - self.centre_xy[1]) * k
        v = self.centre_px[1] - (p[..., 0] - self.centre_xy[0]) * k
        return np.stack([u, v], axis=-1)

    def _fixed(self, xy: np.ndarray) -> np.ndarray:
        return np.rint(self.world_to_pixel(xy) * (1 << self._shift)).astype(np.int32)

    def _background(self, config: SimConfig, seed: int) -> np.ndarray:
        img = np.empty((self.height_px, self.width_px, 3), np.uint8)
        img[:] = _TABLE
        x0, x1, y0, y1 = config.pad_rect_m
        corners = self.world_to_pixel(np.array([[x1, y1], [x0, y0]]))
        (u0, v0), (u1, v1) = np.rint(corners).astype(int)
        cv2.rectangle(img, (min(u0, u1), min(v0, v1)), (max(u0, u1), max(v0, v1)), _PAD, -1)
        sponge = np.random.default_rng(seed).normal(0, 2.5, (self.height_px, self.width_px)).astype(np.float32)
        sponge = cv2.GaussianBlur(sponge, (3, 3), 0.8)
        out = np.clip(img.astype(np.float32) + sponge[..., None], 0, 255).astype(np.uint8)
        return out

    def _thickness(self, metres: float, minimum: int = 2) -> int:
        return max(minimum, int(round(metres * self.scale)))

    def render(self, scene: TopScene, key: int) -> np.ndarray:
        """One RGB uint8 (H, W, 3) frame of ``scene``; ``key`` picks the noise frame."""
        img = self._noisy_backgrounds[key % len(self._noisy_backgrounds)].copy()
        pr = scene.preset
        sh = self._shift
        colour = tuple(int(c) for c in pr.colour_rgb)
        line = self._thickness(pr.width_m if pr.kind == "1d" else 3 * pr.width_m)
        if len(scene.heap_xy) >= 2:
            heap_thick = line if pr.kind == "1d" else self._thickness(0.12 * pr.fabric_width_m + pr.width_m, 4)
            pts = self._fixed(scene.heap_xy)
            if pr.kind == "2d":  # the crumpled fabric under the hem
                shade = tuple(int(0.75 * c) for c in colour)
                cv2.polylines(img, [pts], False, shade, heap_thick, cv2.LINE_8, sh)
            cv2.polylines(img, [pts], False, colour, line, cv2.LINE_8, sh)
        cv2.polylines(img, [self._fixed(scene.hanging_xyz)], False, colour, line, cv2.LINE_8, sh)
        taut = self._fixed(scene.taut_xyz)
        if pr.kind == "2d":  # the fabric hanging below the taut hem, seen from above
            shade = tuple(int(0.8 * c) for c in colour)
            off = np.rint(np.array([0.0, -0.010 * self.scale]) * (1 << sh)).astype(np.int32)
            cv2.polylines(img, [taut + off], False, shade, self._thickness(0.016), cv2.LINE_8, sh)
        cv2.polylines(img, [taut], False, colour, line, cv2.LINE_8, sh)
        tip = tuple(int(c) for c in self._fixed(scene.free_end_xyz))
        cv2.circle(img, tip, self._thickness(0.006 if pr.kind == "1d" else 0.010, 3) << sh,
                   tuple(int(c) for c in pr.tip_colour_rgb), -1, cv2.LINE_8, sh)
        for arm in ("left", "right"):
            self._draw_gripper(img, arm, scene.tcp[arm], float(scene.gripper_openings[("left", "right").index(arm)]))
        return img

    def _draw_gripper(self, img: np.ndarray, arm: str, tcp: np.ndarray, opening: float) -> None:
        sh = self._shift
        centre = tcp[:3, 3]
        shoulder = np.array([*_SHOULDER_XY[arm], centre[2] + 0.1])
        cv2.line(img, tuple(int(c) for c in self._fixed(shoulder)),
                 tuple(int(c) for c in self._fixed(centre + [0.0, 0.0, 0.05])), _ARM, self._thickness(0.045), cv2.LINE_8, sh)
        close = tcp[:3, 0][:2]
        along = tcp[:3, 1][:2]
        if np.linalg.norm(close) < 1e-6 or np.linalg.norm(along) < 1e-6:
            close, along = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        close = close / np.linalg.norm(close)
        along = along / np.linalg.norm(along)
        a, c = 0.5 * _GRIPPER_BODY_M[0], 0.5 * _GRIPPER_BODY_M[1]
        top = centre + [0.0, 0.0, 0.04]  # the gripper body's top face, above the fingers
        body = np.array([np.r_[top[:2] + sa * a * along + sc * c * close, top[2]]
                         for sa, sc in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        cv2.fillConvexPoly(img, self._fixed(body), _GRIPPER, cv2.LINE_8, sh)
        half_open = 0.5 * max(0.0, opening) + 0.5 * _FINGER_M[1]
        fa, fc = 0.5 * _FINGER_M[0], 0.5 * _FINGER_M[1]
        for side in (1, -1):
            fcen = top[:2] + side * half_open * close
            finger = np.array([np.r_[fcen + sa * fa * along + sc * fc * close, top[2]]
                               for sa, sc in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
            cv2.fillConvexPoly(img, self._fixed(finger), _FINGER, cv2.LINE_8, sh)
