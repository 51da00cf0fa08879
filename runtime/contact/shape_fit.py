"""The shape of one contact region: ellipse fit, PCA, or the centre line of a band across the pad.

Step 5 of the contact pipeline (:mod:`vitac.runtime.contact.extractor`): a contour inside
the image is fitted with an ellipse (``cv2.fitEllipse``); one that touches the border, or
whose fit is degenerate, is characterised by PCA of its region; a region spanning the
image (a band crossing the pad) gives the midpoint of its centre line inside the image.
All in working-resolution pixels [px].
"""
from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["fit_contour", "line_in_box"]


def fit_contour(contour: np.ndarray, shape: tuple[int, int], min_ellipse_points: int
                ) -> tuple[float, float, float, float, float, str]:
    """Ellipse fit (preferred) or PCA of one contour, in working pixels.

    Args:
        contour: an OpenCV contour (N, 1, 2) of boundary-pixel centres [px].
        shape: the mask's ``(h, w)`` [px].
        min_ellipse_points: fewest contour points for an ellipse fit.

    Returns:
        ``(u, v, angle [rad], major [px], minor [px], method)``, method ``"ellipse"`` or ``"pca"``.
    """
    h, w = shape
    pts = contour.reshape(-1, 2)
    clipped = bool((pts[:, 0] <= 0).any() or (pts[:, 1] <= 0).any()
                   or (pts[:, 0] >= w - 1).any() or (pts[:, 1] >= h - 1).any())
    if not clipped and len(pts) >= min_ellipse_points:
        (cu, cv_), (d1, d2), deg = cv2.fitEllipse(contour)
        x0, y0 = pts.min(axis=0)
        x1, y1 = pts.max(axis=0)
        if (cv2.contourArea(contour) > 0 and all(math.isfinite(x) for x in (cu, cv_, d1, d2, deg))
                and min(d1, d2) > 0
                and x0 - 0.5 <= cu <= x1 + 0.5 and y0 - 0.5 <= cv_ <= y1 + 0.5
                and max(d1, d2) <= 2.0 * max(x1 - x0, y1 - y0) + 2.0):
            angle = math.radians(deg) if d1 >= d2 else math.radians(deg) + math.pi / 2
            # the contour runs through boundary-pixel centres: the region edge is 0.5 px further out
            return cu, cv_, angle, max(d1, d2) + 1.0, min(d1, d2) + 1.0, "ellipse"
    cu, cv_, angle, major, minor, method = _pca(contour, pts)
    spans = (((pts[:, 0] <= 0).any() and (pts[:, 0] >= w - 1).any())
             or ((pts[:, 1] <= 0).any() and (pts[:, 1] >= h - 1).any()))
    if spans:
        # a band across the pad: its centre line is the principal axis through the centroid;
        # the contact is that line's midpoint inside the image. This takes the position along
        # the band from the image box, not from the mask's pixel-quantised ends and edges.
        segment = _clip_line_to_box(cu, cv_, angle, w, h)
        if segment is not None:
            (u0, v0), (u1, v1) = segment
            length = math.hypot(u1 - u0, v1 - v0)
            if length > 1.0:
                area = cv2.contourArea(contour) + 0.5 * len(pts) + 1.0
                return (u0 + u1) / 2, (v0 + v1) / 2, angle, length, area / length, method
    return cu, cv_, angle, major, minor, method


def _pca(contour: np.ndarray, pts: np.ndarray) -> tuple[float, float, float, float, float, str]:
    """Centroid and principal axes of the contour's region (or of its points if it has no area)."""
    m = cv2.moments(contour)
    if m["m00"] > 1e-6:
        cu, cv_ = m["m10"] / m["m00"], m["m01"] / m["m00"]
        cxx, cyy, cxy = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
    else:  # a line or a point: PCA of the boundary pixels themselves
        p = pts.astype(np.float64)
        cu, cv_ = p.mean(axis=0)
        d = p - (cu, cv_)
        cxx, cyy, cxy = float((d[:, 0] ** 2).mean()), float((d[:, 1] ** 2).mean()), float((d[:, 0] * d[:, 1]).mean())
    angle = 0.5 * math.atan2(2 * cxy, cxx - cyy)
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
    l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 0.0)
    # a uniform ellipse with full axes (A, B) has variances A^2 / 16 and B^2 / 16
    return float(cu), float(cv_), angle, 4 * math.sqrt(l1) + 1.0, 4 * math.sqrt(l2) + 1.0, "pca"


def line_in_box(u: float, v: float, d: tuple[float, float], w: int, h: int) -> tuple[float, float] | None:
    """Parameters ``(t0, t1)`` of the line ``(u, v) + t d`` inside ``[-0.5, w - 0.5] x [-0.5, h - 0.5]``
    (None: it misses the box)."""
    t0, t1 = -math.inf, math.inf
    for p, dk, hi in ((u, d[0], w - 0.5), (v, d[1], h - 0.5)):
        if abs(dk) < 1e-12:
            if not -0.5 <= p <= hi:
                return None
            continue
        a, b = (-0.5 - p) / dk, (hi - p) / dk
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return None if t0 > t1 else (t0, t1)


def _clip_line_to_box(u: float, v: float, angle: float, w: int, h: int
                      ) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """End points of the line through ``(u, v)`` at ``angle`` inside ``[-0.5, w - 0.5] x [-0.5, h - 0.5]``."""
    d = (math.cos(angle), math.sin(angle))
    span = line_in_box(u, v, d, w, h)
    if span is None:
        return None
    t0, t1 = span
    return (u + t0 * d[0], v + t0 * d[1]), (u + t1 * d[0], v + t1 * d[1])
