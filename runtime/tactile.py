"""Geometry of the tactile sensing region: pixels <-> the pad (gripper) frame (paper eq. 6).

The pad frame is the "gripper frame, coincident with the sensor frame" of paper section
IV-C: origin at the centre of the sensing region, ``x`` along image columns ``u``, ``y``
along image rows ``v``, ``z`` the pad normal. Pixel coordinates put pixel centres at
integers, ``u`` to the right, ``v`` down; the sensing-region centre is
``c = ((W - 1) / 2, (H - 1) / 2)``. ``p2m`` is the pixel-to-metre scale in [px/m].

How the pad sits on the gripper (``transform_pad_to_tcp``) is a kinematics setting; by
default image ``u`` runs along the object's direction through the fingers and ``v`` along
the finger towards its opening (see :mod:`vitac.runtime.kinematics`).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import InputError, describe_array


class TactilePad(ConfigModel):
    """The sensing region of a GelSight-type pad and the image that covers it.

    Attributes:
        width_m: sensing-region extent along ``u`` in [m].
        height_m: sensing-region extent along ``v`` in [m].
        image_width_px: tactile image width in [px] (after preprocessing).
        image_height_px: tactile image height in [px].
    """

    width_m: float = Field(0.024, gt=0)
    height_m: float = Field(0.024, gt=0)
    image_width_px: int = Field(480, gt=0)
    image_height_px: int = Field(480, gt=0)

    @model_validator(mode="after")
    def _square_pixels(self) -> "TactilePad":
        su, sv = self.image_width_px / self.width_m, self.image_height_px / self.height_m
        if abs(su - sv) > 1e-6 * su:
            raise ValueError(f"pixels must be square: {su:.1f} px/m along u vs {sv:.1f} px/m along v")
        return self

    @property
    def p2m(self) -> float:
        """Pixel-to-metre scale in [px/m] (paper eq. 6)."""
        return self.image_width_px / self.width_m

    @property
    def centre_px(self) -> np.ndarray:
        """Sensing-region centre ``c = (u_c, v_c)`` in [px]."""
        return np.array([(self.image_width_px - 1) / 2.0, (self.image_height_px - 1) / 2.0])

    def resized(self, width_px: int, height_px: int) -> "TactilePad":
        """The same pad imaged at another resolution."""
        return self.model_copy(update={"image_width_px": width_px, "image_height_px": height_px})

    def pixel_to_pad(self, uv: np.ndarray) -> np.ndarray:
        """Contact pixel(s) ``(..., 2)`` [px] -> pad-frame point(s) ``(..., 3)`` [m] (paper eq. 6).

        ``p_gripper = ((u - u_c) / p2m, (v - v_c) / p2m, 0)``; NaN pixels give NaN points.
        """
        uv = np.asarray(uv, dtype=float)
        if uv.shape[-1:] != (2,):
            raise InputError("uv", "(..., 2) pixel coordinates", describe_array(uv))
        xy = (uv - self.centre_px) / self.p2m
        return np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], axis=-1)

    def pad_to_pixel(self, xyz: np.ndarray) -> np.ndarray:
        """Pad-frame point(s) ``(..., 3)`` [m] -> pixel(s) ``(..., 2)`` [px] (the inverse of eq. 6, z dropped)."""
        xyz = np.asarray(xyz, dtype=float)
        if xyz.shape[-1:] != (3,):
            raise InputError("xyz", "(..., 3) pad-frame points", describe_array(xyz))
        return xyz[..., :2] * self.p2m + self.centre_px

    def contains_px(self, uv: np.ndarray) -> np.ndarray:
        """Whether pixel(s) ``(..., 2)`` lie inside the sensing region (the paper's ``p_t ∈ o^T``)."""
        uv = np.asarray(uv, dtype=float)
        return ((uv[..., 0] >= -0.5) & (uv[..., 0] <= self.image_width_px - 0.5)
                & (uv[..., 1] >= -0.5) & (uv[..., 1] <= self.image_height_px - 0.5))
