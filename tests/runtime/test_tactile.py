"""Pixel <-> pad-frame conversion follows paper eq. 7 and round-trips."""
from __future__ import annotations

import numpy as np
import pytest

from vitac.runtime.errors import ConfigError
from vitac.runtime.config import build_config
from vitac.runtime.tactile import TactilePad


def test_centre_maps_to_origin_and_round_trip():
    """The sensing-region centre is the pad origin; pixel -> pad -> pixel is the identity."""
    pad = TactilePad(width_m=0.02, height_m=0.02, image_width_px=200, image_height_px=200)
    np.testing.assert_allclose(pad.pixel_to_pad(pad.centre_px), [0, 0, 0])
    uv = np.array([[10.0, 150.0], [199.0, 0.0]])
    np.testing.assert_allclose(pad.pad_to_pixel(pad.pixel_to_pad(uv)), uv)
    # 100 px right of centre at 10000 px/m is 10 mm along x
    np.testing.assert_allclose(pad.pixel_to_pad(pad.centre_px + [100, 0])[0], 0.01)


def test_non_square_pixels_refused():
    """A pad whose u and v scales differ is a config error."""
    with pytest.raises(ConfigError):
        build_config(TactilePad, {"width_m": 0.02, "height_m": 0.01, "image_width_px": 100, "image_height_px": 100})
