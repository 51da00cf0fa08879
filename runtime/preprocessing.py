"""The one image pipeline shared by training and the robot: crop box, then resize.

Paper section V trains on 480 x 480 images; the same :class:`ImagePreprocessing` is applied
to every camera frame when episodes are turned into training samples and when the
runtime feeds the exported model, and its settings travel in the ONNX metadata (one per
camera) so that the two can never differ.

Images are RGB ``uint8 (H, W, 3)`` in and out (channel order R, G, B, as the cameras and
episode files deliver them); pixel ``u`` = column, ``v`` = row, pixel centres at integers.
Resizing follows OpenCV's pixel-centre convention, so a source pixel maps to the output by
``u_out = (u_src - x + 0.5) * width_out / width_crop - 0.5`` (:meth:`source_to_output_px`).

With ``start_frame`` the network input is two processed frames side by side, the current
one left and the run's first one right (:meth:`network_image`): a policy that sees one frame
loses an object's free end once the wrist covers it, and the trace's first frame shows the
whole object (issue 17, the MuJoCo rods). The caller keeps the start frame: the controller
for a run, the training set and ``vitac replay`` as frame 0 of the episode.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import field_validator

from vitac.runtime.config import ConfigModel, build_config
from vitac.runtime.errors import InputError, describe_array

__all__ = ["ImagePreprocessing"]


class ImagePreprocessing(ConfigModel):
    """Crop box and output size of one camera's images.

    Attributes:
        crop: ``(x, y, width, height)`` in [px] of the source image, ``x``/``y`` the top-left
            corner; None = the whole frame.
        size: output ``(width, height)`` in [px] (the paper: 480 x 480).
        interpolation: ``"area"`` (``cv2.INTER_AREA``, the right filter for shrinking; when
            enlarging it falls back to ``cv2.INTER_LINEAR``) or ``"linear"``
            (``cv2.INTER_LINEAR`` always).
        start_frame: the network takes this frame and the run's first frame side by side,
            ``(height, 2 * width, 3)`` (:meth:`network_image`); False = the frame alone.
    """

    crop: tuple[int, int, int, int] | None = None
    size: tuple[int, int] = (480, 480)
    interpolation: Literal["area", "linear"] = "area"
    start_frame: bool = False

    @field_validator("crop")
    @classmethod
    def _crop_valid(cls, v: tuple[int, int, int, int] | None) -> tuple[int, int, int, int] | None:
        if v is not None:
            x, y, w, h = v
            if x < 0 or y < 0:
                raise ValueError(f"crop corner (x, y) must be >= 0, got ({x}, {y})")
            if w <= 0 or h <= 0:
                raise ValueError(f"crop width and height must be > 0, got ({w}, {h})")
        return v

    @field_validator("size")
    @classmethod
    def _size_valid(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] <= 0 or v[1] <= 0 or v[0] > 8192 or v[1] > 8192:
            raise ValueError(f"output size (width, height) must be in 1..8192 px, got {v}")
        return v

    # ------------------------------------------------------------------ geometry
    def crop_box(self, image_shape: tuple[int, ...]) -> tuple[int, int, int, int]:
        """The crop ``(x, y, width, height)`` [px] applied to an image of ``image_shape`` (H, W, ...).

        Raises:
            InputError: the crop box does not fit inside the image.
        """
        h_img, w_img = int(image_shape[0]), int(image_shape[1])
        if self.crop is None:
            return 0, 0, w_img, h_img
        x, y, w, h = self.crop
        if x + w > w_img or y + h > h_img:
            raise InputError("image", f"an image containing the crop box (x, y, w, h) = {self.crop}, "
                             f"i.e. at least {x + w} x {y + h} px (W x H)", f"{w_img} x {h_img} px")
        return x, y, w, h

    def output_shape(self) -> tuple[int, int, int]:
        """Shape of :meth:`apply`'s result, ``(height, width, 3)``."""
        return self.size[1], self.size[0], 3

    @property
    def input_size(self) -> tuple[int, int]:
        """``(width, height)`` [px] of the network's image: ``size``, twice as wide with ``start_frame``."""
        return (2 * self.size[0] if self.start_frame else self.size[0]), self.size[1]

    def input_shape(self) -> tuple[int, int, int]:
        """Shape of :meth:`network_image`'s result, ``(height, width, 3)`` of :attr:`input_size`."""
        return self.input_size[1], self.input_size[0], 3

    def source_to_output_px(self, uv: np.ndarray, image_shape: tuple[int, ...]) -> np.ndarray:
        """Source pixel(s) ``(..., 2)`` [px] -> output pixel(s) of :meth:`apply` on ``image_shape``."""
        x, y, w, h = self.crop_box(image_shape)
        uv = np.asarray(uv, dtype=float)
        if uv.shape[-1:] != (2,):
            raise InputError("uv", "(..., 2) pixel coordinates", describe_array(uv))
        scale = np.array([self.size[0] / w, self.size[1] / h])
        return (uv - (x, y) + 0.5) * scale - 0.5

    def output_to_source_px(self, uv: np.ndarray, image_shape: tuple[int, ...]) -> np.ndarray:
        """Output pixel(s) ``(..., 2)`` [px] of :meth:`apply` -> source pixel(s) (the inverse map)."""
        x, y, w, h = self.crop_box(image_shape)
        uv = np.asarray(uv, dtype=float)
        if uv.shape[-1:] != (2,):
            raise InputError("uv", "(..., 2) pixel coordinates", describe_array(uv))
        scale = np.array([w / self.size[0], h / self.size[1]])
        return (uv + 0.5) * scale - 0.5 + (x, y)

    # ------------------------------------------------------------------ pipeline
    def apply(self, image: np.ndarray) -> np.ndarray:
        """Crop and resize one RGB ``uint8 (H, W, 3)`` image to ``uint8 (size[1], size[0], 3)``.

        Returns a new C-contiguous array (never a view of ``image``).

        Raises:
            InputError: not a uint8 (H, W, 3) array, or the crop box does not fit.
        """
        if not isinstance(image, np.ndarray):
            raise InputError("image", "a numpy uint8 array (H, W, 3) RGB", type(image).__name__)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise InputError("image", "uint8 (H, W, 3) RGB", describe_array(image))
        x, y, w, h = self.crop_box(image.shape)
        patch = image[y:y + h, x:x + w]
        out_w, out_h = self.size
        if (w, h) == (out_w, out_h):
            return patch.copy()  # C-contiguous, never aliasing the caller's frame
        shrinking = out_w <= w and out_h <= h
        flag = cv2.INTER_AREA if (self.interpolation == "area" and shrinking) else cv2.INTER_LINEAR
        return cv2.resize(patch, (out_w, out_h), interpolation=flag)

    def network_image(self, frame: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
        """The network's image from processed frames (outputs of :meth:`apply`).

        Without ``start_frame`` it is ``frame`` itself (``start`` is not read); with it,
        ``[frame | start]`` along the width, ``start`` being the run's first processed frame.

        Raises:
            InputError: ``start`` missing, or either image not of :meth:`output_shape`.
        """
        if not self.start_frame:
            return frame
        want = self.output_shape()
        for name, image in (("frame", frame), ("start", start)):
            if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.shape != want:
                raise InputError(name, f"a processed uint8 frame {want} (the model takes the run's first frame "
                                 f"beside the current one)", describe_array(image))
        return np.concatenate([frame, start], axis=1)

    def episode_image(self, read: Callable[[int], np.ndarray], t: int) -> np.ndarray:
        """The network's image at frame ``t`` of a recording; ``read(i)`` gives raw frame ``i``.

        Frame 0 is the start frame: a recording begins where its run began.
        """
        frame = self.apply(read(t))
        return self.network_image(frame, self.apply(read(0)) if self.start_frame else None)

    # ------------------------------------------------------------------ serialisation
    def to_metadata(self) -> dict[str, Any]:
        """JSON-ready settings (for the ONNX metadata): ``{"crop": [...] | None, "size": [...], "interpolation": ...,
        "start_frame": bool}``."""
        return self.model_dump(mode="json")

    @classmethod
    def from_metadata(cls, data: dict[str, Any], source: str | None = None) -> "ImagePreprocessing":
        """Settings back from :meth:`to_metadata`; ConfigError naming the field (and ``source``) if invalid."""
        return build_config(cls, data, source)
