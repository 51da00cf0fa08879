"""The tactile sensor's brightness drift since the reference frame, measured on a coarse grid.

A GelSight's LEDs warm up and its exposure wanders, so a frame taken later than the
reference is brighter or darker all over; the median change over a 15 x 15 grid of cells
measures that drift and leaves out an imprint covering less than half the pad.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["DRIFT_GRID", "coarse_grid", "median_change"]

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
