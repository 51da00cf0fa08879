"""Camera capture: OpenCV and replay backends, a latest-frame thread per stream, stale/frozen checks.

Backends implement :class:`vitac.runtime.camera.Camera` (the simulator's renderers do too,
in :mod:`vitac.runtime.sim`):

- :class:`OpenCVCamera`: ``cv2.VideoCapture`` on a device index, a file/URL, or a GStreamer
  pipeline string (anything containing ``!``), with resolution and fps requests;
- :class:`ReplayCamera`: the frames of a recorded episode file (or an array), in order.

:class:`LatestFrameCapture` runs one thread per stream that keeps only the newest frame and
its capture timestamp, so the control loop never reads a queued, old picture.
:class:`StreamMonitor` turns a stream's frames into a verdict: *stale* (the newest frame is
older than a timeout, or the stream stopped delivering) or *frozen* (new frames keep
arriving but are byte-identical, the signature of a hung driver re-sending its buffer).
DESIGN.md: a stale or frozen stream is a fault, never a silent reuse.
"""
from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vitac.runtime.camera import Camera, Frame
from vitac.runtime.errors import ControllerError, InputError, describe_array

__all__ = ["CaptureError", "OpenCVCamera", "ReplayCamera", "LatestFrameCapture", "StreamProblem", "StreamMonitor"]


class CaptureError(ControllerError):
    """A camera could not be opened or stopped delivering.

    Attributes:
        camera: the stream's name.
    """

    def __init__(self, camera: str, message: str):
        self.camera = camera
        super().__init__(f"camera {camera!r}: {message}")


class OpenCVCamera(Camera):
    """A ``cv2.VideoCapture`` stream (frames converted BGR -> RGB).

    Args:
        source: device index (``0``), a file path or URL, or a GStreamer pipeline string
            (recognised by a ``!``; it should end in ``appsink``).
        name: stream name (``top``, ``tactile``).
        width: requested frame width [px] (None = the device default).
        height: requested frame height [px].
        fps: requested frame rate [Hz].
        capture_latency_s: time from the exposure to the frame's arrival here [s]; the
            frame's timestamp is ``arrival - capture_latency_s``, its capture time, so the
            controller can start a chunk at the moment the picture shows (a USB camera is
            typically 50-150 ms; measure it once per camera, see ``docs/robot-bringup.md``).
        clock: timestamp source [s] (``time.monotonic``).
    """

    def __init__(self, source: int | str, name: str = "camera", width: int | None = None,
                 height: int | None = None, fps: float | None = None, capture_latency_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic):
        if not (np.isfinite(capture_latency_s) and 0.0 <= capture_latency_s < 2.0):
            raise InputError(f"cameras.{name}.capture_latency_s", "a latency in [0, 2) s", repr(capture_latency_s))
        self.source, self.name = source, name
        self.width, self.height, self.fps = width, height, fps
        self.capture_latency_s = float(capture_latency_s)
        self.clock = clock
        self._cap = None
        self._index = -1

    def start(self) -> None:
        """Open the device.

        Raises:
            CaptureError: it does not open.
        """
        import cv2

        if self._cap is not None:
            return
        src = self.source
        if isinstance(src, str) and src.isdigit():
            src = int(src)
        if isinstance(src, str) and "!" in src:
            cap = cv2.VideoCapture(src, cv2.CAP_GSTREAMER)
        else:
            cap = cv2.VideoCapture(src)
        if not cap.isOpened():
            raise CaptureError(self.name, f"cannot open source {self.source!r} "
                                          f"(device present? GStreamer support: {'!' in str(self.source)})")
        if self.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(self.width))
        if self.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(self.height))
        if self.fps:
            cap.set(cv2.CAP_PROP_FPS, float(self.fps))
        self._cap = cap

    def read(self) -> Frame:
        """Block for the next frame.

        Raises:
            CaptureError: the stream ended or the device failed.
        """
        import cv2

        if self._cap is None:
            self.start()
        ok, bgr = self._cap.read()
        stamp = self.clock() - self.capture_latency_s
        if not ok or bgr is None:
            raise CaptureError(self.name, f"no frame from {self.source!r} (stream ended or device lost)")
        if bgr.ndim == 2:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        else:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        self._index += 1
        return Frame(np.ascontiguousarray(rgb), stamp, self._index)

    def stop(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ReplayCamera(Camera):
    """Frames of a recording, one per :meth:`read`, stamped with the recording's timestamps.

    Args:
        frames: (T, H, W, 3) RGB uint8 frames.
        timestamps: (T,) capture times [s]; None = ``index / fps``.
        name: stream name.
        fps: frame rate used when ``timestamps`` is None [Hz].
        loop: start over after the last frame instead of raising.
        realtime: behave like a live camera: deliver at ``fps`` (``read`` blocks until the
            next frame is due) and stamp frames with ``clock()`` instead of the recording's
            times (dry runs of the controller on recorded images).
        clock: the live clock [s] for ``realtime``.
    """

    def __init__(self, frames: np.ndarray, timestamps: np.ndarray | None = None, name: str = "camera",
                 fps: float = 30.0, loop: bool = False, realtime: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) == 0:
            raise InputError("frames", "RGB uint8 (T>0, H, W, 3)", describe_array(frames))
        if timestamps is None:
            timestamps = np.arange(len(frames)) / float(fps)
        timestamps = np.asarray(timestamps, dtype=float)
        if timestamps.shape != (len(frames),):
            raise InputError("timestamps", f"({len(frames)},)", describe_array(timestamps))
        self.frames, self.timestamps, self.name, self.loop = frames, timestamps, name, loop
        self.fps, self.realtime, self.clock = float(fps), bool(realtime), clock
        self._next = 0
        self._served = -1
        self._due: float | None = None

    @classmethod
    def from_episode(cls, path: str | Path, camera: str, loop: bool = False) -> "ReplayCamera":
        """The ``camera`` stream (``top`` | ``tactile``) of an episode file.

        Raises:
            EpisodeError: the file is missing, foreign or truncated.
        """
        from vitac.runtime.episode import Episode

        ep = Episode.open(path)
        stamps = ep.timestamps if getattr(ep, "timestamps", None) is not None else None
        return cls(ep.images(camera), stamps, name=camera, fps=ep.meta.fps, loop=loop)

    def __len__(self) -> int:
        return len(self.frames)

    def read(self) -> Frame:
        """The next recorded frame.

        Raises:
            CaptureError: the recording is exhausted (and ``loop`` is off).
        """
        i = self._next
        if i >= len(self.frames):
            if not self.loop:
                raise CaptureError(self.name, f"replay exhausted after {len(self.frames)} frames")
            i = 0
        self._next = i + 1
        self._served += 1  # the stream's frame counter keeps increasing across loops
        if self.realtime:
            now = self.clock()
            self._due = now if self._due is None else self._due + 1.0 / self.fps
            if self._due > now:
                time.sleep(self._due - now)
            return Frame(self.frames[i], self.clock(), self._served)
        return Frame(self.frames[i], float(self.timestamps[i]), self._served)

    def seek(self, index: int) -> None:
        """The next read returns recorded frame ``index``."""
        self._next = int(index)


class LatestFrameCapture:
    """A thread that keeps the newest frame of one camera.

    Args:
        camera: the backend (its ``read`` may block until the next frame).
        clock: the clock of the frame timestamps, for ages [s].
        retry_s: pause after a read error before trying again [s].
    """

    def __init__(self, camera: Camera, clock: Callable[[], float] = time.monotonic, retry_s: float = 0.05):
        self.camera, self.clock, self.retry_s = camera, clock, retry_s
        self.name = camera.name
        self._latest: Frame | None = None
        self._error: BaseException | None = None
        self._cond = threading.Condition()
        self._running = False
        self._thread: threading.Thread | None = None
        self.frames_read = 0

    def start(self) -> None:
        if self._running:
            return
        self.camera.start()
        self._running = True
        self._thread = threading.Thread(target=self._loop, name=f"vitac-capture-{self.name}", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while self._running:
            try:
                frame = self.camera.read()
            except Exception as exc:  # kept for health(); the monitor sees the stream go stale
                with self._cond:
                    self._error = exc
                time.sleep(self.retry_s)
                continue
            with self._cond:
                self._latest, self._error = frame, None
                self.frames_read += 1
                self._cond.notify_all()

    def latest(self) -> Frame | None:
        """The newest frame (None before the first)."""
        with self._cond:
            return self._latest

    @property
    def error(self) -> BaseException | None:
        """The last read error, cleared by the next good frame."""
        with self._cond:
            return self._error

    def wait_for_frame(self, after_index: int = -1, timeout: float = 1.0) -> Frame | None:
        """Block until a frame newer than ``after_index`` arrives (or ``timeout`` [s])."""
        with self._cond:
            self._cond.wait_for(lambda: self._latest is not None and self._latest.index > after_index, timeout)
            return self._latest

    def stop(self) -> None:
        """Stop the thread and the camera; idempotent."""
        self._running = False
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        self.camera.stop()


@dataclasses.dataclass(frozen=True)
class StreamProblem:
    """What is wrong with a stream.

    Attributes:
        camera: the stream name.
        kind: ``stale`` or ``frozen``.
        message: in words, with the figures.
        age_s: age of the newest frame [s].
        identical_frames: consecutive identical frames seen.
    """

    camera: str
    kind: str
    message: str
    age_s: float
    identical_frames: int


class StreamMonitor:
    """Stale/frozen detection for one stream.

    Args:
        camera: the stream name (for messages).
        stale_timeout_s: a newest frame older than this is stale [s].
        frozen_frames: this many consecutive new-but-identical frames is frozen.
    """

    def __init__(self, camera: str, stale_timeout_s: float = 0.2, frozen_frames: int = 30):
        self.camera, self.stale_timeout_s, self.frozen_frames = camera, float(stale_timeout_s), int(frozen_frames)
        self.reset()

    def reset(self) -> None:
        self._last_index: int | None = None
        self._last_probe: np.ndarray | None = None
        self._last_image: np.ndarray | None = None
        self.identical = 0

    @staticmethod
    def _probe(image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        return image[:: max(1, h // 16), :: max(1, w // 16)].copy()

    def check(self, frame: Frame | None, now: float) -> StreamProblem | None:
        """Verdict on the newest ``frame`` at clock time ``now`` [s]; None when healthy."""
        if frame is None:
            return StreamProblem(self.camera, "stale", f"camera {self.camera!r} has delivered no frame",
                                 float("inf"), 0)
        age = now - frame.timestamp
        if age > self.stale_timeout_s:
            return StreamProblem(self.camera, "stale", f"camera {self.camera!r}: newest frame is {age * 1e3:.0f} ms "
                                 f"old (limit {self.stale_timeout_s * 1e3:.0f} ms)", age, self.identical)
        if self._last_index is None or frame.index != self._last_index:
            probe = self._probe(frame.image)
            same = (self._last_probe is not None and probe.shape == self._last_probe.shape
                    and np.array_equal(probe, self._last_probe) and np.array_equal(frame.image, self._last_image))
            self.identical = self.identical + 1 if same else 0
            self._last_index, self._last_probe, self._last_image = frame.index, probe, frame.image
        if self.identical + 1 >= self.frozen_frames:
            return StreamProblem(self.camera, "frozen", f"camera {self.camera!r}: {self.identical + 1} consecutive "
                                 f"byte-identical frames (limit {self.frozen_frames})", age, self.identical)
        return None
