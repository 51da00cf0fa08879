"""Simulated cameras: the :class:`~vitac.runtime.camera.Camera` interface over the world's renderers.

A :class:`SimCamera` renders on :meth:`~SimCamera.read` at the current sim time (pull-based,
no thread): the timestamp is the sim time, and the frame index increases by one each time a
read finds the sim time moved (reading twice at the same instant returns the same frame,
rendered once). ``"top"`` renders the top view at the camera's size, ``"tactile"`` the
right gripper's tactile image (the pad's image size).

A real camera delivers a picture some time after its exposure. ``delay_s`` models that: a
read returns the newest frame rendered at or before ``now - delay_s`` (the frames of earlier
reads are kept; before the first one old enough, the oldest is returned: the scene was at
rest before the run). Its timestamp is the capture time (``stamp="capture"``, what a camera
with a known latency reports) or the arrival time (``stamp="arrival"``, a camera stamped on
arrival, the uncompensated case).
"""
from __future__ import annotations

import collections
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
        delay_s: exposure-to-arrival delay [s] (0 = the picture of now).
        stamp: ``"capture"`` (timestamp = exposure time) or ``"arrival"`` (timestamp = read time).
    """

    def __init__(self, name: str, render: Callable[[], np.ndarray], clock: Callable[[], float],
                 delay_s: float = 0.0, stamp: str = "capture"):
        if name not in SIM_CAMERA_NAMES:
            raise InputError("name", f"one of {SIM_CAMERA_NAMES}", repr(name))
        if not (np.isfinite(delay_s) and 0.0 <= delay_s <= 1.0):
            raise InputError(f"{name}_camera_delay_s", "a delay in [0, 1] s", repr(delay_s))
        if stamp not in ("capture", "arrival"):
            raise InputError("camera_stamp", "'capture' or 'arrival'", repr(stamp))
        self.name = name
        self._render, self._clock = render, clock
        self.delay_s, self.stamp = float(delay_s), stamp
        self._last: Frame | None = None
        self._history: collections.deque[Frame] = collections.deque()
        self._index, self._last_exposure = -1, float("nan")
        self.renders = 0

    def read(self) -> Frame:
        """The frame the camera delivers at the current sim time (each exposure rendered once)."""
        t = float(self._clock())
        if self._history and t < self._history[-1].timestamp:  # the world was reset
            self.reset()
        if not self._history or t != self._history[-1].timestamp:
            image = self._render()
            image.setflags(write=False)
            self.renders += 1
            self._history.append(Frame(image=image, timestamp=t, index=-1))
        due = t - self.delay_s + 1e-9
        while len(self._history) > 1 and self._history[1].timestamp <= due:
            self._history.popleft()
        exposure = self._history[0]
        if self._last is None or exposure.timestamp != self._last_exposure:
            self._index += 1
            stamp = exposure.timestamp if self.stamp == "capture" else t  # arrival: when first delivered
            self._last = Frame(image=exposure.image, timestamp=stamp, index=self._index)
            self._last_exposure = exposure.timestamp
        return self._last

    def reset(self) -> None:
        """Forget every frame (the next read renders and starts the index at 0)."""
        self._last, self._index = None, -1
        self._last_exposure = float("nan")
        self._history.clear()
