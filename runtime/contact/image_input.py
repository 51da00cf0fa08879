"""Validation of the images the contact package is given: uint8 RGB (H, W, 3) or grey (H, W), >= 8 px."""
from __future__ import annotations

import numpy as np

from vitac.runtime.errors import InputError, describe_array

__all__ = ["check_image"]


def check_image(name: str, image: object) -> np.ndarray:
    """``image`` itself if it is a uint8 RGB (H, W, 3) or grey (H, W) array of at least 8 x 8 px.

    Args:
        name: what the image is, for the error message (``"tactile"``, ``"reference"``).
        image: the candidate image.

    Raises:
        InputError: not a numpy array, not uint8, another shape, or smaller than 8 x 8 px.
    """
    if not isinstance(image, np.ndarray):
        raise InputError(name, "a numpy uint8 array (H, W, 3) RGB or (H, W) grey", type(image).__name__)
    if image.dtype != np.uint8:
        raise InputError(name, "dtype uint8 (H, W, 3) RGB or (H, W) grey", describe_array(image))
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise InputError(name, "shape (H, W, 3) RGB or (H, W) grey", describe_array(image))
    if image.shape[0] < 8 or image.shape[1] < 8:
        raise InputError(name, "an image at least 8 x 8 px", describe_array(image))
    return image
