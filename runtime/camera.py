"""The camera interface: the latest frame of one stream, with its capture time.

Backends: OpenCV devices/GStreamer, the simulator's renderers, replay from an episode file.
Frames are RGB ``uint8 (H, W, 3)``; timestamps are ``time.monotonic()`` seconds (or the
simulator's clock).
"""
from __future__ import annotations

import abc
import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Frame:
    """One captured image.

    Attributes:
        image: RGB uint8 (H, W, 3).
        timestamp: capture time [s].
        index: frame counter of the stream (increases by one per new frame).
    """

    image: np.ndarray
    timestamp: float
    index: int


class Camera(abc.ABC):
    """A named image stream."""

    name: str = "camera"

    @abc.abstractmethod
    def read(self) -> Frame:
        """The latest frame (never an older one than a previous call returned)."""

    def start(self) -> None:
        """Start capturing (no-op for pull-based backends)."""

    def stop(self) -> None:
        """Stop capturing; idempotent."""
