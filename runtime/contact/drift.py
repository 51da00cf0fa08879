"""The tactile sensor's brightness drift since the reference frame, measured on a coarse grid.

A GelSight's LEDs warm up and its exposure wanders, so a frame taken later than the
reference is brighter or darker all over; the median change over a 15 x 15 grid of cells
measures that drift and leaves out an imprint covering less than half the pad.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["DRIFT_GRID", "coarse_grid", "median_change", "GainOffsetDrift"]

DRIFT_GRID = 15  # cells per side of the grid the brightness drift is measured on (odd: exact median)


def coarse_grid(image: np.ndarray) -> np.ndarray:
    """``image`` box-averaged onto the drift grid, float32 ``(cells, C)``."""
    small = cv2.resize(image, (DRIFT_GRID, DRIFT_GRID), interpolation=cv2.INTER_AREA).astype(np.float32)
    return small.reshape(DRIFT_GRID * DRIFT_GRID, -1)


def median_change(image: np.ndarray, reference_coarse: np.ndarray) -> np.ndarray:
    """Median per-channel change of ``image`` against the reference's :func:`coarse_grid`, ``(C,)`` [grey levels].

    The sensor's overall brightness drift since the reference frame (LED temperature,
    exposure); an imprint covering less than half the pad does not move it.
    """
    d = coarse_grid(image) - reference_coarse
    mid = d.shape[0] // 2
    return np.partition(d, mid, axis=0)[mid]


#: side of the grid the per-pixel gain and offset are fitted on, and the fit's window there [cells]
GAIN_GRID, GAIN_WINDOW = 24, 7
#: regularisation of the gain towards 1 [grey levels^2]: flat windows fit an offset only
GAIN_EPS = 25.0


class GainOffsetDrift:
    """Low-frequency per-pixel drift ``frame ~ a * reference + b`` since the reference, per channel.

    A real sensor's drift between two reference refreshes is not one number: its LEDs warm up
    and its exposure wanders, which scales the bright centre and the dark border differently
    (a gain), on top of an offset. Fitted by local least squares on a ``GAIN_GRID`` grid over
    windows of ``GAIN_WINDOW`` cells (about a third of the pad, so an imprint is a minority of
    any window), the gain regularised towards 1 (``GAIN_EPS``), twice: the second fit leaves
    out the cells the first one could not explain by more than ``threshold`` (the contact).
    Both maps are upsampled bilinearly to the working size.

    Args:
        reference: float32 (h, w, C) reference at the working resolution [grey levels].
        valid: (h, w) gel region (nonzero = gel), or None.
        threshold: residual above which a cell is an imprint, not drift [grey levels].
    """

    def __init__(self, reference: np.ndarray, valid: np.ndarray | None, threshold: float):
        n = GAIN_GRID
        self.shape, self.threshold = reference.shape, float(threshold)
        self.r_c = cv2.resize(reference, (n, n), interpolation=cv2.INTER_AREA).reshape(n, n, -1)
        v = (np.ones(reference.shape[:2], np.float32) if valid is None else (valid > 0).astype(np.float32))
        self.v_ok = cv2.resize(v, (n, n), interpolation=cv2.INTER_AREA) > 0.5
        self.rr_c = self.r_c * self.r_c

    def fit(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(a, b)`` float32 (h, w, C) for ``frame`` (float32, the reference's shape): the corrected
        reference is ``a * reference + b``."""
        h, w = self.shape[:2]
        n = GAIN_GRID
        f_c = cv2.resize(frame, (n, n), interpolation=cv2.INTER_AREA).reshape(n, n, -1)
        r_c, k = self.r_c, (GAIN_WINDOW, GAIN_WINDOW)
        keep = self.v_ok.astype(np.float32)
        rf_c = r_c * f_c
        for _ in range(2):
            wgt = keep[..., None]
            sw = np.maximum(cv2.boxFilter(keep, -1, k, borderType=cv2.BORDER_REFLECT), 1e-3).reshape(n, n, 1)
            stack = np.concatenate([wgt * r_c, wgt * f_c, wgt * self.rr_c, wgt * rf_c], axis=2)
            sums = cv2.boxFilter(stack, -1, k, borderType=cv2.BORDER_REFLECT).reshape(n, n, -1) / sw
            c = r_c.shape[2]
            mr, mf, mrr, mrf = sums[..., :c], sums[..., c:2 * c], sums[..., 2 * c:3 * c], sums[..., 3 * c:]
            a = (np.maximum(mrf - mr * mf, -1e6) + GAIN_EPS) / (np.maximum(mrr - mr * mr, 0.0) + GAIN_EPS)
            b = mf - a * mr
            resid = np.abs(f_c - (a * r_c + b)).max(axis=2)
            new_keep = (resid < self.threshold) & self.v_ok
            if new_keep.sum() < 0.25 * n * n:  # the imprint covers most of the pad: trust the first fit
                break
            keep = new_keep.astype(np.float32)
        ab = cv2.resize(np.concatenate([a, b], axis=2).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        c = r_c.shape[2]
        ab = ab.reshape(h, w, 2 * c)
        return ab[..., :c], ab[..., c:]
