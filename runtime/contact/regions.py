"""From a contact mask to contacts: pieces of one elongated imprint merged, several contacts, confidence.

Step 5 of the contact pipeline with a sensor calibration (:mod:`vitac.runtime.contact.extractor`).
On a real sensor a faint wire breaks into pieces along its line, and a colour-shaded
ridge into bands on either side of its crest; the largest piece alone is off the imprint's
centre (10-27 px measured at 480 px). So:

1. connected regions of the mask (8-connected) of at least a quarter of the minimum area;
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


def _pca(ys: np.ndarray, xs: np.ndarray) -> tuple[float, float, float, float, float]:
    cu, cv_ = float(xs.mean()), float(ys.mean())
    dx, dy = xs - cu, ys - cv_
    cxx, cyy, cxy = float((dx * dx).mean()), float((dy * dy).mean()), float((dx * dy).mean())
    angle = 0.5 * math.atan2(2 * cxy, cxx - cyy)
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
    return cu, cv_, angle, 4 * math.sqrt(tr / 2 + disc) + 1.0, 4 * math.sqrt(max(tr / 2 - disc, 0.0)) + 1.0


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
    n, labels, stats, _ = cv2.connectedComponentsWithStats((mask > 0).view(np.uint8), connectivity=8)
    pieces = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < 0.25 * min_area_px:
            continue
        x0, y0 = stats[i, cv2.CC_STAT_LEFT], stats[i, cv2.CC_STAT_TOP]
        ys, xs = np.nonzero(labels[y0:y0 + stats[i, cv2.CC_STAT_HEIGHT], x0:x0 + stats[i, cv2.CC_STAT_WIDTH]] == i)
        ys, xs = ys + y0, xs + x0
        cu, cv_, angle, major, minor = _pca(ys, xs)
        pieces.append({"ids": [i], "ys": ys, "xs": xs, "pca": (cu, cv_, angle, major, minor)})
    merged = True
    while merged and len(pieces) > 1:
        merged = False
        pieces.sort(key=lambda p: -p["ys"].size)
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
                    a["ids"] += b["ids"]
                    a["ys"], a["xs"] = np.concatenate([a["ys"], b["ys"]]), np.concatenate([a["xs"], b["xs"]])
                    a["pca"] = _pca(a["ys"], a["xs"])
                    pieces.remove(b)
                    merged = True
                    break
            if merged:
                break
    thr = np.asarray(threshold, dtype=np.float32)
    out = []
    for p in pieces:
        area = float(p["ys"].size)
        if area < min_area_px:
            continue
        ratio = signal[p["ys"], p["xs"]] / (thr[p["ys"], p["xs"]] if thr.ndim else float(thr))
        confidence = float(1.0 - math.exp(-max(float(ratio.mean()) - 1.0, 0.0)))
        if len(p["ids"]) == 1:
            i = p["ids"][0]
            x0, y0, bw, bh = (int(stats[i, k]) for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                         cv2.CC_STAT_HEIGHT))
            region = (labels[y0:y0 + bh, x0:x0 + bw] == i).astype(np.uint8)
            contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(x0, y0))
            contour = max(contours, key=len)
            cu, cv_, angle, major, minor, method = fit_contour(contour, mask.shape, min_ellipse_points)
        else:
            cu, cv_, angle, major, minor = p["pca"]
            method = "merged"
        out.append(Region(cu, cv_, angle, major, minor, area, method, confidence, len(p["ids"])))
    out.sort(key=lambda r: -r.area)
    return out
