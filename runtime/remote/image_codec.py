"""How the robot sends its two images to the policy server: raw, JPEG or PNG (OpenCV).

- ``raw``: the preprocessed RGB uint8 ``(H, W, 3)`` array as bytes (``H*W*3`` bytes; 27.6 kB at
  96², 691 kB at 480²); the server sees exactly what the local policy would, so outputs are
  identical bit for bit. Right on a wired gigabit link or loopback.
- ``jpeg``: lossy, ``jpeg_quality`` in [1, 100] (OpenCV's scale; 90 by default); about 10x
  smaller for camera pictures, at the price of encode/decode time on both sides and outputs
  close to, not equal to, the local ones. Right on Wi-Fi or a shared network.
- ``png``: lossless (outputs identical), smaller than raw on smooth images, slowest to encode.

Images are sent *after* the model's preprocessing (crop/resize), so only the model's input
size ever crosses the network. OpenCV codes BGR: the RGB array is swapped before encoding and
after decoding, so what arrives is RGB again.
"""
from __future__ import annotations

from typing import Any, Literal

import numpy as np

from vitac.runtime.errors import InputError, describe_array

__all__ = ["ImageCodec", "IMAGE_CODECS", "encode_image", "decode_image"]

ImageCodec = Literal["raw", "jpeg", "png"]
IMAGE_CODECS: tuple[str, ...] = ("raw", "jpeg", "png")
_EXT = {"jpeg": ".jpg", "png": ".png"}


def encode_image(image: np.ndarray, codec: str, jpeg_quality: int = 90, png_level: int = 1) -> Any:
    """One RGB uint8 ``(H, W, 3)`` image as it goes on the wire.

    Args:
        image: RGB uint8 (H, W, 3).
        codec: ``raw`` (the array itself), ``jpeg`` or ``png``.
        jpeg_quality: JPEG quality in [1, 100].
        png_level: PNG compression level in [0, 9] (1: fast, most of the gain).

    Returns:
        The array (``raw``) or ``{"__image__": codec, "shape": [H, W, 3], "data": bytes}``.

    Raises:
        InputError: not an RGB uint8 image, or an unknown codec.
    """
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise InputError("image", "RGB uint8 (H, W, 3)", describe_array(a))
    if codec == "raw":
        return np.ascontiguousarray(a)
    if codec not in _EXT:
        raise InputError("image_codec", f"one of {IMAGE_CODECS}", repr(codec))
    import cv2

    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if codec == "jpeg" else \
        [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)]
    ok, buf = cv2.imencode(_EXT[codec], cv2.cvtColor(a, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise InputError("image", f"an image OpenCV can encode as {codec}", describe_array(a))
    return {"__image__": codec, "shape": list(a.shape), "data": buf.tobytes()}


def decode_image(value: Any, name: str) -> np.ndarray:
    """The RGB uint8 ``(H, W, 3)`` image a wire value holds (an array, or an encoded image map).

    Args:
        value: what :func:`encode_image` produced, after the wire.
        name: the field name, for errors (``top``).

    Raises:
        InputError: neither an array nor a decodable image of the announced shape.
    """
    if isinstance(value, np.ndarray):
        return value
    if not isinstance(value, dict) or value.get("__image__") not in _EXT or not isinstance(value.get("data"), bytes):
        raise InputError(name, "a uint8 array or an encoded image {__image__: jpeg|png, shape, data}",
                         type(value).__name__)
    import cv2

    bgr = cv2.imdecode(np.frombuffer(value["data"], np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(name, f"a decodable {value['__image__']} image", f"{len(value['data'])} undecodable bytes")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    shape = tuple(value.get("shape") or ())
    if shape and rgb.shape != shape:
        raise InputError(name, f"an image of shape {shape} (as announced)", describe_array(rgb))
    return rgb
