"""Mechanism-level grasp mechanics: sliding, slack, drift, drop and over-tracing (paper section III).

Not a physics engine: the object is a curve whose traced part is taut and straight from the
fixed point ``p_0`` along its true direction ``d`` (the paper's "locally straight, tensioned"
assumption, section IV-C), pinched by the right gripper. Per servo step, with the pad frame
of the right gripper (origin ``o``, axes ``e_u`` along the object through the fingers,
``e_v`` toward the finger opening, normal ``e_n`` the closing direction):

- Sliding: ``sigma_c = (o - p_0) . d`` is where the pad centre sits along the object. The
  material at the pad centre is ``s_c = max(s_c, sigma_c)``: moving away from ``p_0`` pulls
  the object through the fingers (it is inextensible and held at ``p_0``); moving back
  sticks and slackens the segment, the object does not go back.
- Across: the object lies where its taut line is, so moving the gripper across it (along
  ``e_v``) shifts the imprint by the opposite amount; offsets along the closing direction
  ``e_n`` are absorbed by the pinch (they bend the segment, the tactile image does not
  change).
- Rotation: the imprint angle is the in-pad angle of ``d`` projected on the pad plane, so
  turning the gripper about the pad normal turns the imprint.
- Drift (2D hems): the fabric dangling out of the fingers pulls the hem toward the opening
  (``+v``) by ``drift_per_slide`` per metre slid plus a slow creep, both proportional to the
  weight per length over the friction coefficient (heavier drifts more; paper section V-D).
- Snags: at seeded arc positions the object catches and jumps across the finger by a
  seeded amount (:func:`~vitac.runtime.sim.layout.sample_snags`).
- Drop: the band's centre line farther than the sensing region's half-height (+ margin)
  from the pad centre, or the fingers opened wider than the object.
- Over-tracing: the free end passes the trailing edge of the sensing region.

The imprint on the gel is the band (object width) around that line, cut at the free end and
clipped to the sensing region; its centre is what contact extraction recovers (see
:func:`imprint_centre`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["PadFrame", "Band", "clip_polygon_to_rect", "polygon_area", "imprint_centre", "band_polygon"]

#: length used for the "infinite" trailing side of the band (toward p_0) in [m].
_FAR = 1.0


@dataclasses.dataclass(frozen=True)
class PadFrame:
    """The tactile pad frame in the world: origin and axes (each (3,)).

    Attributes:
        origin: pad centre in the world [m].
        e_u: image ``u`` axis (along the object through the fingers) [-].
        e_v: image ``v`` axis (toward the finger opening) [-].
        e_n: pad normal (the closing direction) [-].
    """

    origin: np.ndarray
    e_u: np.ndarray
    e_v: np.ndarray
    e_n: np.ndarray

    @classmethod
    def from_transform(cls, transform_pad_to_world: np.ndarray) -> "PadFrame":
        t = np.asarray(transform_pad_to_world, dtype=float)
        return cls(origin=t[:3, 3].copy(), e_u=t[:3, 0].copy(), e_v=t[:3, 1].copy(), e_n=t[:3, 2].copy())

    def to_pad(self, p: np.ndarray) -> np.ndarray:
        """World point (3,) -> in-plane pad coordinates ``(a, b)`` along ``(e_u, e_v)`` [m]."""
        r = np.asarray(p, dtype=float) - self.origin
        return np.array([r @ self.e_u, r @ self.e_v])

    def to_world(self, ab: np.ndarray) -> np.ndarray:
        """In-plane pad coordinates ``(a, b)`` [m] -> world point (3,) [m]."""
        return self.origin + ab[0] * self.e_u + ab[1] * self.e_v


@dataclasses.dataclass(frozen=True)
class Band:
    """The object's imprint band in pad coordinates [m].

    Attributes:
        point: a point of the band's centre line (2,) [m] where the material's arc length is
            ``arc_at_point``.
        direction: unit in-pad direction of the object away from ``p_0`` (2,).
        width_m: band width [m].
        arc_at_point: arc length of the material at ``point`` [m].
        length_m: object length ``L`` [m]; the band ends at arc ``L`` (the free end).
    """

    point: np.ndarray
    direction: np.ndarray
    width_m: float
    arc_at_point: float
    length_m: float

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the band, on the ``+v`` side (toward the finger opening)."""
        n = np.array([-self.direction[1], self.direction[0]])
        return n if n[1] > 0 or (n[1] == 0 and n[0] >= 0) else -n

    @property
    def offset_m(self) -> float:
        """Signed distance of the centre line from the pad centre along :attr:`normal` [m]."""
        return float(self.point @ self.normal)

    @property
    def angle_rad(self) -> float:
        """Direction of the band w.r.t. ``+u`` in ``(-pi/2, pi/2]`` [rad] (an undirected line)."""
        a = math.atan2(self.direction[1], self.direction[0])
        if a <= -math.pi / 2:
            a += math.pi
        elif a > math.pi / 2:
            a -= math.pi
        return a

    @property
    def end_lambda_m(self) -> float:
        """Distance along :attr:`direction` from :attr:`point` to the free end [m]."""
        return self.length_m - self.arc_at_point

    def arc_at(self, ab: np.ndarray) -> float:
        """Arc length of the material at pad point ``ab`` (projected on the centre line) [m]."""
        return self.arc_at_point + float((np.asarray(ab) - self.point) @ self.direction)


def band_polygon(band: Band, half_width_m: float, half_height_m: float,
                 width_m: float | None = None, lateral_shift_m: float = 0.0) -> np.ndarray:
    """The band's visible imprint: its rectangle cut at the free end, clipped to the region.

    Args:
        band: the band.
        half_width_m: half the sensing region's extent along ``u`` [m].
        half_height_m: half its extent along ``v`` [m].
        width_m: band width [m] (default ``band.width_m``).
        lateral_shift_m: shift of the band along its normal [m] (the 2D fabric part).

    Returns:
        (K, 2) convex polygon in pad coordinates [m]; K = 0 when nothing is visible.
    """
    w = band.width_m if width_m is None else width_m
    f, n = band.direction, band.normal
    c = band.point + lateral_shift_m * n
    lam_end = band.end_lambda_m
    lam_start = -_FAR
    if lam_end <= lam_start:
        return np.zeros((0, 2))
    quad = np.array([c + lam_start * f - 0.5 * w * n, c + lam_end * f - 0.5 * w * n,
                     c + lam_end * f + 0.5 * w * n, c + lam_start * f + 0.5 * w * n])
    return clip_polygon_to_rect(quad, -half_width_m, half_width_m, -half_height_m, half_height_m)


def clip_polygon_to_rect(poly: np.ndarray, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a polygon (K, 2) to the rectangle ``[x0, x1] x [y0, y1]``."""
    pts = [tuple(p) for p in poly]
    for axis, bound, keep_less in ((0, x1, True), (0, x0, False), (1, y1, True), (1, y0, False)):
        if not pts:
            break
        out = []
        for i in range(len(pts)):
            cur, prev = pts[i], pts[i - 1]
            cin = cur[axis] <= bound if keep_less else cur[axis] >= bound
            pin = prev[axis] <= bound if keep_less else prev[axis] >= bound
            if cin != pin:
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                out.append((prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])))
            if cin:
                out.append(cur)
        pts = out
    return np.array(pts, dtype=float).reshape(-1, 2)


def polygon_area(poly: np.ndarray) -> float:
    """Area of a simple polygon (K, 2) (shoelace formula), in the square of its unit."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def _centroid(poly: np.ndarray) -> np.ndarray:
    x, y = poly[:, 0], poly[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = cross.sum() / 2.0
    if abs(a) < 1e-30:
        return poly.mean(axis=0)
    return np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6.0 * a)


def imprint_centre(poly: np.ndarray) -> np.ndarray:
    """Centre of the visible imprint polygon (K, 2): its area centroid (same unit as ``poly``).

    This is the true contact point the simulator reports. The paper localises the contact by
    an ellipse fit of the imprint's largest contour, or PCA of the region (section IV-C). A
    band always reaches the border of the sensing region (it comes from ``p_0``), so the
    project's extractor characterises it by its region (PCA): the area centroid. For a band
    crossing two opposite sides of the region this is exactly the midpoint of the visible
    centre-line segment; where the band is cut by the region's edge along its length (a
    contact near the edge) or ends at the free end, the centroid moves with the visible part,
    as the region's does. NaN when the polygon is empty.
    """
    if len(poly) < 3:
        return np.full(2, np.nan)
    return _centroid(np.asarray(poly, dtype=float))
