"""The centre weight of paper eq. 4: the per-sample weight of the local centre loss (eq. 5)."""
from __future__ import annotations

import math

import numpy as np

from vitac.runtime.errors import InputError, describe_array

__all__ = ["centre_weight"]


def centre_weight(contact_uv: np.ndarray, centre_uv: np.ndarray) -> np.ndarray:
    """Centre weight ``w = exp(-||p - c|| / ||c||)`` of paper eq. 4.

    The paper writes the denominator as ``c``; we read it as ``||c||`` (the distance from the
    image corner to the sensing-region centre), so a contact at the centre weighs 1 and one
    at the image corner ``exp(-1)``. A frame without contact (NaN row) gets the floor
    ``exp(-1)``: no evidence of a centred grasp, no extra weight.

    Args:
        contact_uv: contact pixels ``(..., 2)`` [px], NaN where there is no contact.
        centre_uv: sensing-region centre ``c = (u_c, v_c)`` [px], shape ``(2,)``.

    Returns:
        weights ``(...)`` in ``[exp(-1) or less, 1]`` (contacts beyond the corner distance
        weigh less than ``exp(-1)``).

    Raises:
        InputError: shapes are not ``(..., 2)`` and ``(2,)``, or the centre is zero or not finite.
    """
    p = np.asarray(contact_uv, dtype=float)
    c = np.asarray(centre_uv, dtype=float)
    if p.ndim < 1 or p.shape[-1] != 2:
        raise InputError("contact_uv", "(..., 2) contact pixels", describe_array(p))
    if c.shape != (2,):
        raise InputError("centre_uv", "(2,) sensing-region centre", describe_array(c))
    norm_c = float(np.hypot(c[0], c[1]))
    if not math.isfinite(norm_c) or norm_c <= 0:
        raise InputError("centre_uv", "a finite, non-zero centre", repr(c.tolist()))
    dist = np.hypot(p[..., 0] - c[0], p[..., 1] - c[1])
    w = np.exp(-dist / norm_c)
    return np.where(np.isnan(dist), math.exp(-1.0), w)
