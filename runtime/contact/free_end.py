"""The object's free end seen in the tactile image: :func:`find_free_end` (a stop cue).

While the gripper slides along a cable or a hem, the imprint is a band that crosses the
sensing region; once the free end has entered the pad the band stops inside it, with the
end's rounded cap, while its other side still leaves the image towards the left gripper.
:func:`find_free_end` finds that case in a contact mask (the one the extractor thresholds,
:meth:`~vitac.runtime.contact.ContactExtractor.extract_with_free_end`):

1. the largest 8-connected region; its centroid ``m`` and principal axis ``d`` (PCA of
   its pixels), the pixel projections ``t = (p - m) . d`` with extremes ``t_lo``, ``t_hi``
   and the band's mean width ``b = N / (t_hi - t_lo + 1)`` (``N`` pixels);
2. an extremity is **clipped by the field of view** when one of its pixels (within
   ``max(b, 2)`` px of it along ``d``) lies on an image border the band can leave through
   (``|n . d| > exit_cos`` for that border's normal ``n``; a band *along* the bottom border
   does not leave through it), or when it is within 1.5 px of where the axis line leaves
   the image;
3. a **free end** is an extremity that is not clipped while the other one is (the material
   goes on towards the other gripper), on a band at least ``min_aspect`` times as long as
   it is wide (a round press is not an end). Its distance ahead of the image centre ``c``,
   along the band towards the end, is ``ahead = (e - c) . d_end - b / 2`` [px]: the cap's
   radius comes off, so ``ahead`` is where the object's centre line ends (negative once the
   end has passed the centre).

Measured (offline, ``docs/experiments/free_end_in_demos.py``, with the gel reference frame
as the controller extracts): on the 62 training demonstrations of the MuJoCo engine's seen
objects (cable, shoelace, towel, cloth; 96 px, 24 mm pad; 26,043 frames) and 14 of the
unseen rope and napkin (4,946 frames), the end is found in every frame where the truth has
it ≤ 8 mm ahead of the pad centre (699 of 699; ≤ 10 mm: 91 %, an end within ~2 mm of the
pad's edge counts as clipped); its position error there is a median -0.1 mm on the rods
(5-95 %: -0.4 to +0.2 mm) and -0.9 mm on the hems (-1.4 to +0.5 mm). It is also reported,
wrongly, in 492 frames while more than 15 mm is left (476 of them on hems: a hem that lifts
off the gel before the edge of the pad, a heap's fold that ends in it), all in the first
56 % of the trace: the stop rule
(:class:`~vitac.runtime.control.completion_stop.CompletionStop`) believes the cue only once
the completion head is past a gate. Pure numpy and OpenCV, in working-resolution
pixels of the mask, reported in input pixels.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from vitac.runtime.contact.shape_fit import line_in_box

__all__ = ["FreeEnd", "find_free_end"]


@dataclasses.dataclass(frozen=True)
class FreeEnd:
    """The free end of the object inside the tactile image, in input-image pixels.

    Attributes:
        u, v: the end of the band's centre line [px] (the cap's radius taken off).
        direction: unit ``(du, dv)`` along the band towards the end.
        ahead_px: distance of the end ahead of the image centre along ``direction`` [px]
            (negative once the end has passed the centre).
        width_px: the band's mean width [px].
        image_width_px: width of the image it was found in [px].
    """

    u: float
    v: float
    direction: tuple[float, float]
    ahead_px: float
    width_px: float
    image_width_px: int

    @property
    def ahead_fraction(self) -> float:
        """``ahead_px`` as a fraction of the image width (unit-free: any pad, any resolution)."""
        return self.ahead_px / self.image_width_px


def find_free_end(mask: np.ndarray, f: int = 1, *, image_width_px: int | None = None, exit_cos: float = 0.2,
                  min_aspect: float = 2.0, min_pixels: int = 12) -> FreeEnd | None:
    """The free end in a contact mask, or None (no band, a band crossing the pad, a blob).

    Args:
        mask: (h, w) contact mask, nonzero = contact (working resolution).
        f: the working downscale factor: input pixel ``u = f u_w + (f - 1) / 2``.
        image_width_px: the input image's width [px] (default ``f`` times the mask's).
        exit_cos: smallest ``|n . d|`` for a border to clip an extremity (module docstring).
        min_aspect: smallest band length / width for a region to count as a band.
        min_pixels: smallest region [working px].
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats((np.asarray(mask) > 0).view(np.uint8), connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < min_pixels:
        return None
    vs, us = np.nonzero(labels == k)
    pts = np.stack([us, vs], axis=1).astype(np.float64)
    m = pts.mean(axis=0)
    d = pts - m
    _, vecs = np.linalg.eigh(d.T @ d / len(pts))
    axis = vecs[:, 1]
    t = d @ axis
    t_lo, t_hi = float(t.min()), float(t.max())
    width = len(pts) / (t_hi - t_lo + 1.0)
    if t_hi - t_lo + 1.0 < min_aspect * width:
        return None
    h, w = mask.shape[:2]
    reach = max(width, 2.0)
    t0, t1 = line_in_box(float(m[0]), float(m[1]), (float(axis[0]), float(axis[1])), w, h)  # m is inside

    def clipped(sel: np.ndarray, gap: float) -> bool:
        if gap < 1.5:
            return True
        uu, vv = us[sel], vs[sel]
        return ((abs(axis[0]) > exit_cos and bool((uu <= 0).any() or (uu >= w - 1).any()))
                or (abs(axis[1]) > exit_cos and bool((vv <= 0).any() or (vv >= h - 1).any())))

    lo_clipped = clipped(t <= t_lo + reach, t_lo - t0)
    hi_clipped = clipped(t >= t_hi - reach, t1 - t_hi)
    if lo_clipped == hi_clipped:
        return None
    t_end, toward = (t_hi, axis) if lo_clipped else (t_lo, -axis)
    end = m + t_end * axis
    ahead = float((end - ((w - 1) / 2.0, (h - 1) / 2.0)) @ toward) - width / 2.0
    end = end - toward * width / 2.0
    off = (f - 1) / 2.0
    return FreeEnd(u=f * float(end[0]) + off, v=f * float(end[1]) + off,
                   direction=(float(toward[0]), float(toward[1])), ahead_px=f * ahead, width_px=f * width,
                   image_width_px=int(image_width_px or f * w))
