"""One tactile contact: :class:`Contact`, the extractor's result, in input-image pixels [px]."""
from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Contact"]


@dataclasses.dataclass(frozen=True)
class Contact:
    """One tactile contact in input-image pixels.

    Attributes:
        u, v: contact pixel [px] (``u`` column, ``v`` row, pixel centres at integers).
        angle_rad: major-axis direction w.r.t. ``+u`` (towards ``+v``), in (-pi/2, pi/2].
        major_px, minor_px: full axis lengths of the fitted (or moment-equivalent) ellipse [px].
        area_px: contact region area in [px^2].
        method: ``"ellipse"`` (``cv2.fitEllipse`` on the contour), ``"pca"`` (region moments)
            or ``"merged"`` (several pieces of one elongated imprint, PCA of their union).
        confidence: in [0, 1]: how far the region's signal stands above its threshold
            (``1 - exp(-(mean signal / threshold - 1))``); 1 for a strong imprint.
        n_contacts: separate contacts found in the frame (this one is the largest).
        pieces: pieces merged into this contact (1 = one region).
    """

    u: float
    v: float
    angle_rad: float
    major_px: float
    minor_px: float
    area_px: float
    method: str
    confidence: float = 1.0
    n_contacts: int = 1
    pieces: int = 1

    @property
    def uv(self) -> np.ndarray:
        """The contact pixel ``(u, v)`` as a float array [px]."""
        return np.array([self.u, self.v])
