"""How episode data is coded: per-camera image codecs and the JSON of attributes and events.

Image codecs, chosen by measurement (480x480 RGB, 40 synthetic GelSight-like tactile frames
and 10 top-camera-like frames from :mod:`vitac.runtime.benches.synthetic_tactile`, OpenCV 5,
contended 2-core machine):

=========  ===============  ==============  ===========================================
codec      tactile kB/frame top kB/frame    contact shift vs lossless (median / max)
=========  ===============  ==============  ===========================================
PNG l1     430 (enc 19 ms)  390 (15 ms)     0 / 0 px (labels exactly recomputable)
JPEG q95   69 (enc 1 ms)    48              0.07 / 1.6 px, no detection flips
JPEG q90   40               26              0.07 / 2.3 px, no detection flips
JPEG q75   19               11              0.10 / 2.3 px, no detection flips
=========  ===============  ==============  ===========================================

On the simulator's own 480x480 renders (shoelace, 20 frames) PNG is 409 kB (tactile) and
177 kB (top) per frame, JPEG q95 66/40 kB and JPEG q90 40/29 kB, and JPEG shifts contacts
by a median 0.02 px (max 0.1 px with the stored reference frame, 1.7 px without).

So the top camera defaults to JPEG q90 (15x smaller than PNG; nothing is computed from it
but the policy input), and the tactile image to lossless PNG level 1 (levels 3-9 save < 2 %
on noisy sensor images and cost 1.3-40x the time) because the labels are computed from it and
must be recomputable exactly. Where disk or bandwidth matter more (30 fps of PNG tactile is
~13 MB/s), ``tactile="jpeg"`` with ``jpeg_quality=95`` shifts contacts by < 0.1 px typically
(< 2 px worst case, i.e. < 0.1 mm at the default 20,000 px/m); both are per-camera options.
"""
from __future__ import annotations

import enum
import json
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel, build_config
from vitac.runtime.errors import ConfigError, EpisodeError, InputError, describe_array

__all__ = ["ImageCodec", "decode_image", "as_codec", "dumps_json"]


class ImageCodec(ConfigModel):
    """How one camera's frames are compressed in the file.

    Attributes:
        codec: ``png`` (lossless), ``jpeg`` (lossy) or ``raw`` (uncompressed bytes).
        jpeg_quality: JPEG quality 1-100.
        png_level: PNG zlib level 0-9 (1 = fast, files within a few % of level 9 on noisy images).
    """

    codec: Literal["png", "jpeg", "raw"]
    jpeg_quality: int = Field(90, ge=1, le=100)
    png_level: int = Field(1, ge=0, le=9)

    def encode(self, rgb: np.ndarray) -> np.ndarray:
        """RGB uint8 ``(H, W, 3)`` -> 1-D uint8 bytes of the coded image."""
        if self.codec == "raw":
            return np.ascontiguousarray(rgb).reshape(-1).copy()
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        if self.codec == "jpeg":
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        else:
            ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, self.png_level])
        if not ok:  # pragma: no cover - OpenCV refuses only malformed arrays, checked before
            raise InputError("image", f"an image OpenCV can encode as {self.codec}", describe_array(rgb))
        return buf.reshape(-1)


def decode_image(data: np.ndarray, codec: str, height: int, width: int, where: str, path: Path) -> np.ndarray:
    """1-D uint8 coded bytes -> RGB uint8 ``(height, width, 3)``; EpisodeError if corrupt."""
    if codec == "raw":
        if data.size != height * width * 3:
            raise EpisodeError(path, f"{where}: raw image has {data.size} bytes, expected {height * width * 3}")
        return data.reshape(height, width, 3)
    bgr = cv2.imdecode(np.asarray(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.shape != (height, width, 3):
        raise EpisodeError(path, f"{where}: cannot decode the {codec} image to ({height}, {width}, 3)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def as_codec(value: "ImageCodec | str | dict", camera: str) -> ImageCodec:
    """An :class:`ImageCodec` from a codec, a codec name or a dict; ConfigError names ``camera``."""
    if isinstance(value, ImageCodec):
        return value
    if isinstance(value, str):
        value = {"codec": value}
    try:
        return build_config(ImageCodec, value)
    except ConfigError as exc:
        raise ConfigError(f"{camera}.{exc.field}", exc.value, exc.reason) from None


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, enum.Enum):
        return x.value
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def dumps_json(value: Any, name: str) -> str:
    """``value`` as JSON (numpy arrays and scalars, enums and paths allowed); InputError names ``name``."""
    try:
        return json.dumps(value, default=_json_default, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise InputError(name, "JSON-serialisable data", str(exc)) from None
