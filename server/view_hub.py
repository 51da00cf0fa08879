"""Live camera views for every MJPEG client at once: one grab and one JPEG per view per frame.

Each MJPEG client used to read the views and encode its own JPEG in the event loop's
default thread pool, the pool every ``asyncio.to_thread`` caller shares: clients blocked
in it (event streams) starved the camera views. :class:`ViewHub` owns one thread of its
own; while any client watches, it reads ``controller.latest_views()`` at ``fps`` [Hz],
encodes the watched views there, and wakes every client with the same bytes. The cost of
the views no longer grows with the number of clients, and no other work can take its thread.

Each frame may carry its capture time on this host's ``time.monotonic`` clock (the
``X-Frame-Time`` header of its MJPEG part, for the display-latency figure of
:mod:`vitac.server.bench_display`): :attr:`ViewHub.stamps` is a run subscriber that notes,
per policy step, when that step's camera frames were captured (the frame timestamp's age on
the plant clock, taken off ``time.monotonic`` at the step), keyed by the image objects the
controller's views then hand out. A run started with ``subscribers=[hub.stamps]`` has its
frames stamped; frames of other runs, and of the idle views, go out without the header.
"""
from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import numpy as np

from vitac.runtime.control.subscribers import RunSubscriber

log = logging.getLogger(__name__)


def encode_jpeg(rgb: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of an RGB uint8 image."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


class FrameStamps(RunSubscriber):
    """Capture times of the views a run hands out, on ``time.monotonic`` (module docstring).

    Args:
        clock: the plant clock of the frame timestamps (``controller.plant.now``) [s].
        keep: steps remembered (the hub reads the newest; a few seconds at 30 Hz).
    """

    def __init__(self, clock, keep: int = 64):
        self.clock = clock
        self._lock = threading.Lock()
        # id(top image) -> (the image, kept so its id is not reused; {view: capture time})
        self._by_image: collections.OrderedDict[int, tuple[np.ndarray, dict[str, float]]] = collections.OrderedDict()
        self._keep = int(keep)

    def on_step(self, record) -> None:
        frames = record.observation.frames
        top = frames.get("top")
        if top is None:
            return
        mono, plant_now = time.monotonic(), float(self.clock())
        times = {view: mono - max(0.0, plant_now - float(f.timestamp)) for view, f in frames.items() if f is not None}
        with self._lock:
            self._by_image[id(top.image)] = (top.image, times)
            while len(self._by_image) > self._keep:
                self._by_image.popitem(last=False)

    def lookup(self, images: dict[str, np.ndarray]) -> dict[str, float]:
        """{view: capture time [s, monotonic]} of views read together from ``latest_views()``
        ({} when their step was not stamped)."""
        top = images.get("top")
        if top is None:
            return {}
        with self._lock:
            entry = self._by_image.get(id(top))
        if entry is None or entry[0] is not top:
            return {}
        return {v: t for v, t in entry[1].items() if v in images}


class ViewHub:
    """Shared MJPEG frames of one controller's views.

    Args:
        controller: has ``latest_views() -> {name: RGB uint8 image}``.
        fps: frame rate [Hz].
    """

    def __init__(self, controller: Any, fps: float):
        self._controller, self.period_s = controller, 1.0 / fps
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vitac-views")
        self._watchers: dict[str, int] = {}
        self._frames: dict[str, tuple[int, bytes, float | None]] = {}
        plant = getattr(controller, "plant", None)
        self.stamps = FrameStamps(plant.now if plant is not None else time.monotonic)
        self._seq = 0
        self._tick: asyncio.Event | None = None
        self._task: asyncio.Task | None = None
        self._closed = False

    async def has_view(self, view: str) -> bool:
        """Whether the controller offers ``view`` now (read in the hub's thread: reading the
        views may render them)."""
        loop = asyncio.get_running_loop()
        return view in await loop.run_in_executor(self._executor, self._controller.latest_views)

    def watch(self, view: str) -> None:
        """A client starts watching ``view`` (call on the event loop)."""
        self._watchers[view] = self._watchers.get(view, 0) + 1
        if self._tick is None:
            self._tick = asyncio.Event()
        if self._task is None or self._task.done():
            self._frames.clear()  # frames of an earlier watch are stale
            self._task = asyncio.get_running_loop().create_task(self._produce(), name="vitac-views")

    def unwatch(self, view: str) -> None:
        """A client stops watching ``view``."""
        left = self._watchers.get(view, 1) - 1
        if left > 0:
            self._watchers[view] = left
        else:
            self._watchers.pop(view, None)

    async def next_frame(self, view: str, after: int, timeout_s: float) -> tuple[int, bytes, float | None] | None:
        """The first frame of ``view`` newer than sequence number ``after``: (seq, JPEG, capture
        time on ``time.monotonic`` or None when unknown), or None after ``timeout_s`` [s]."""
        while True:
            frame = self._frames.get(view)
            if frame is not None and frame[0] > after:
                return frame
            tick = self._tick
            if tick is None or self._closed:
                return None
            try:
                await asyncio.wait_for(tick.wait(), timeout_s)
            except asyncio.TimeoutError:
                return None

    def _grab(self, views: list[str]) -> dict[str, tuple[bytes, float | None]]:
        """Runs in the hub's thread: read the views and encode the watched ones (with their
        capture times where known)."""
        images = self._controller.latest_views()
        times = self.stamps.lookup(images)
        return {v: (encode_jpeg(images[v]), times.get(v)) for v in views if images.get(v) is not None}

    async def _produce(self) -> None:
        loop = asyncio.get_running_loop()
        while self._watchers and not self._closed:
            started = loop.time()
            try:
                jpegs = await loop.run_in_executor(self._executor, self._grab, list(self._watchers))
            except Exception:  # noqa: BLE001 - a failed grab must not end the views for good
                if self._closed:
                    break
                log.exception("reading or encoding the camera views failed")
                jpegs = {}
            self._seq += 1
            for view, (jpeg, captured) in jpegs.items():
                self._frames[view] = (self._seq, jpeg, captured)
            tick, self._tick = self._tick, asyncio.Event()
            if tick is not None:
                tick.set()
            await asyncio.sleep(max(0.0, self.period_s - (loop.time() - started)))

    def close(self) -> None:
        """Stop producing (clients see no new frame and end); idempotent, from any thread."""
        self._closed = True
        self._executor.shutdown(wait=False, cancel_futures=True)
