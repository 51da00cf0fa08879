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
        method: ``"ellipse"`` (``cv2.fitEllipse`` on the contour) or ``"pca"`` (region moments).
    """

    u: float
    v: float
    angle_rad: float
    major_px: float
    minor_px: float
    area_px: float
    method: str

    @property
    def uv(self) -> np.ndarray:
        """The contact pixel ``(u, v)`` as a float array [px]."""
        return np.array([self.u, self.v])
