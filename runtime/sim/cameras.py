"""Simulated cameras: the :class:`~vitac.runtime.camera.Camera` interface over the world's renderers.

A :class:`SimCamera` renders on :meth:`~SimCamera.read` at the current sim time (pull-based,
no thread): the timestamp is the sim time, and the frame index increases by one each time a
read finds the sim time moved (reading twice at the same instant returns the same frame,
rendered once). ``"top"`` renders the top view at the camera's size, ``"tactile"`` the
right gripper's tactile image (the pad's image size).
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vitac.runtime.camera import Camera, Frame
from vitac.runtime.errors import InputError

__all__ = ["SimCamera", "SIM_CAMERA_NAMES"]

SIM_CAMERA_NAMES = ("top", "tactile")


class SimCamera(Camera):
    """One simulated stream.

    Args:
        name: ``"top"`` or ``"tactile"``.
        render: callable returning the RGB uint8 frame now.
        clock: callable returning the sim time [s].
    """

    def __init__(self, name: str, render: Callable[[], np.ndarray], clock: Callable[[], float]):
        if name not in SIM_CAMERA_NAMES:
            raise InputError("name", f"one of {SIM_CAMERA_NAMES}", repr(name))
        self.name = name
        self._render, self._clock = render, clock
        self._last: Frame | None = None
        self._index = -1
        self.renders = 0

    def read(self) -> Frame:
        """The frame at the current sim time (rendered on the first read at that time)."""
        t = float(self._clock())
        if self._last is not None and t == self._last.timestamp:
            return self._last
        if self._last is not None and t < self._last.timestamp:  # the world was reset
            self._index = -1
        self._index += 1
        image = self._render()
        image.setflags(write=False)
        self.renders += 1
        self._last = Frame(image=image, timestamp=t, index=self._index)
        return self._last

    def reset(self) -> None:
        """Forget the last frame (the next read renders and starts the index at 0)."""
        self._last, self._index = None, -1
