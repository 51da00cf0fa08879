"""From a contact mask to contacts: pieces of one elongated imprint merged, several contacts, confidence.

Step 5 of the contact pipeline with a sensor calibration (:mod:`vitac.runtime.contact.extractor`).
On a real sensor a faint wire breaks into pieces along its line, and a colour-shaded
ridge into bands on either side of its crest; the largest piece alone is off the imprint's
centre (10-27 px measured at 480 px). So:

1. the regions of the mask (outer contours, filled; their pixel moments) of at least a
   quarter of the minimum area;
2. an elongated region (axis ratio >= 2), largest first, absorbs every other region whose
   centroid lies within ``merge_distance`` of its axis line and which is either compact or
   elongated along the same axis (within ``merge_angle_deg``), repeatedly; the merged
   contact is the PCA of the union (centroid, principal axis, extent);
3. every resulting contact of at least the minimum area is reported, largest first;
4. its confidence is ``1 - exp(-(m - 1))`` with ``m`` the mean of signal / threshold over
   its pixels (1 at the threshold: confidence 0; twice the threshold: 0.63).
"""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from vitac.runtime.contact.shape_fit import fit_contour

__all__ = ["Region", "find_regions"]


@dataclasses.dataclass
class Region:
    """One contact at the working resolution [px]: centre, axis angle [rad], full axes, area, method, pixels."""

    u: float
    v: float
    angle: float
    major: float
    minor: float
    area: float
    method: str
    confidence: float
    pieces: int


def _raw_moments(region: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """Raw pixel moments ``(m00, m10, m01, m20, m11, m02)`` of a 0/1 crop placed at ``(x0, y0)`` (additive)."""
    m = cv2.moments(region, binaryImage=True)
    m00, m10, m01 = m["m00"], m["m10"], m["m01"]
    return np.array([m00, m10 + x0 * m00, m01 + y0 * m00, m["m20"] + 2 * x0 * m10 + x0 * x0 * m00,
                     m["m11"] + x0 * m01 + y0 * m10 + x0 * y0 * m00, m["m02"] + 2 * y0 * m01 + y0 * y0 * m00])


def _pca(raw: np.ndarray) -> tuple[float, float, float, float, float]:
    """Centroid, principal-axis angle and full axes (``4 sqrt(lambda) + 1``) from raw moments [px]."""
    m00, m10, m01, m20, m11, m02 = raw
    cu, cv_ = m10 / m00, m01 / m00
    cxx, cyy, cxy = m20 / m00 - cu * cu, m02 / m00 - cv_ * cv_, m11 / m00 - cu * cv_
    angle = 0.5 * math.atan2(2 * cxy, cxx - cyy)
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
    return (float(cu), float(cv_), angle, 4 * math.sqrt(max(tr / 2 + disc, 0.0)) + 1.0,
            4 * math.sqrt(max(tr / 2 - disc, 0.0)) + 1.0)


def _axis_gap(a: float, b: float) -> float:
    d = abs(a - b) % math.pi
    return min(d, math.pi - d)


def _off_line(cu: float, cv_: float, angle: float, pu: float, pv: float) -> float:
    return abs(-(pu - cu) * math.sin(angle) + (pv - cv_) * math.cos(angle))


def find_regions(mask: np.ndarray, signal: np.ndarray, threshold: np.ndarray | float, min_area_px: float,
                 merge_angle_rad: float, merge_distance_px: float, min_ellipse_points: int) -> list[Region]:
    """The contacts of ``mask`` (uint8 0/255) at the working resolution, largest first (module docstring).

    Args:
        mask: the filtered contact mask.
        signal: float32 imprint signal of the same shape [grey levels].
        threshold: the threshold it was cut at (scalar or per pixel) [grey levels].
        min_area_px: smallest contact area at the working resolution [px^2].
        merge_angle_rad, merge_distance_px: the merging rule's tolerances.
        min_ellipse_points: fewest contour points for an ellipse fit of a single region.
    """
    contours, _ = cv2.findContours((mask > 0).view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    thr = np.asarray(threshold, dtype=np.float32)
    ratio = signal / thr if thr.ndim else signal * (1.0 / float(thr))
    pieces = []
    for contour in contours:
        x0, y0, w, h = cv2.boundingRect(contour)
        region = np.zeros((h, w), np.uint8)
        cv2.drawContours(region, [contour], -1, 1, cv2.FILLED, offset=(-x0, -y0))
        area = float(cv2.countNonZero(region))
        if area < 0.25 * min_area_px:
            continue
        raw = _raw_moments(region, x0, y0)
        ratio_sum = cv2.mean(ratio[y0:y0 + h, x0:x0 + w], mask=region)[0] * area
        pieces.append({"contours": [contour], "raw": raw, "ratio_sum": ratio_sum, "pca": _pca(raw)})
    merged = True
    while merged and len(pieces) > 1:
        merged = False
        pieces.sort(key=lambda p: -p["raw"][0])
        for a in pieces:
            cu, cv_, angle, major, minor = a["pca"]
            if major < 2.0 * minor:
                continue
            for b in pieces:
                if b is a:
                    continue
                bu, bv, bangle, bmajor, bminor = b["pca"]
                aligned = bmajor < 2.0 * bminor or _axis_gap(angle, bangle) <= merge_angle_rad
                if aligned and _off_line(cu, cv_, angle, bu, bv) <= merge_distance_px:
                    a["contours"] += b["contours"]
                    a["raw"] = a["raw"] + b["raw"]
                    a["ratio_sum"] += b["ratio_sum"]
                    a["pca"] = _pca(a["raw"])
                    pieces = [q for q in pieces if q is not b]  # by identity: == would compare arrays
                    merged = True
                    break
            if merged:
                break
    out = []
    for p in pieces:
        area = float(p["raw"][0])
        if area < min_area_px:
            continue
        confidence = float(1.0 - math.exp(-max(p["ratio_sum"] / area - 1.0, 0.0)))
        if len(p["contours"]) == 1:
            cu, cv_, angle, major, minor, method = fit_contour(p["contours"][0], mask.shape, min_ellipse_points)
        else:
            cu, cv_, angle, major, minor = p["pca"]
            method = "merged"
        out.append(Region(cu, cv_, angle, major, minor, area, method, confidence, len(p["contours"])))
    out.sort(key=lambda r: -r.area)
    return out
