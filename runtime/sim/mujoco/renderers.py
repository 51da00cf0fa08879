"""The offscreen renderers of one MuJoCo environment: one per thread and camera, read back checked, closed together.

An OpenGL context is current in one thread at a time, so each thread that renders gets its
own ``mujoco.Renderer`` per camera role and image size (:func:`~vitac.runtime.sim.mujoco.mj.make_renderer`).

Defences against a frame that was never read back (docs/simulator-mujoco.md, "Session 15"):

- **Released after every frame** (:func:`~vitac.runtime.sim.mujoco.mj.make_renderer`): with
  EGL a context stays bound to the thread that last made it current, even after that thread
  has ended, and then no other thread can free it (``EGL_BAD_ACCESS``). Every evaluation trial
  renders in its own thread, so each trial's renderers used to leak.
- **Closed deterministically.** :meth:`RendererPool.close` frees every renderer (the
  environment's ``close``, at the end of an evaluation trial or a collected episode). Left to
  the garbage collector (an environment holds reference cycles), a renderer is freed at an
  arbitrary moment from whichever thread triggers a collection, possibly in the middle of
  another renderer's frame. These leaked, collector-freed contexts are the suspected cause of
  the two evaluation trials (in 300, sessions 14-15) whose tactile depth held NaN pixels.
- **Read-back checked.** Each image is rendered into a buffer pre-filled with a sentinel (NaN
  for depth [m], a fixed byte for RGB). ``glReadPixels`` writes all of it or, with no current
  context, nothing: a depth map with any NaN, or an RGB image still bitwise the sentinel, is
  rendered again (a warning is logged) and, after ``retries`` more tries, is a
  :class:`~vitac.runtime.errors.SimError` naming the camera and ``MUJOCO_GL``. Without the
  sentinel such a frame is ``np.empty``'s leftover memory: mostly plausible numbers.
"""
from __future__ import annotations

import logging
import os
import threading
from typing import Any

import numpy as np

from vitac.runtime.errors import SimError
from vitac.runtime.sim.mujoco.mj import make_renderer

__all__ = ["RendererPool", "RGB_SENTINEL"]

log = logging.getLogger(__name__)

#: The byte an RGB buffer is filled with before the read-back (an image still all this was not read).
RGB_SENTINEL = 0xA5


class RendererPool:
    """The renderers of one compiled model, keyed by (thread, camera role, height, width).

    One lock covers making, using and closing them, so :meth:`close` waits for a frame in
    progress on another thread. A renderer of a thread that has ended is closed when the next
    renderer is made (a daemon runs each trace in a new thread; its environment lives on).

    Args:
        model: the ``mujoco.MjModel`` they render.
        retries: renders again after a frame that was not read back, before failing.
    """

    def __init__(self, model: Any, retries: int = 2):
        self.model, self.retries = model, int(retries)
        self._renderers: dict[tuple[int, str, int, int], Any] = {}
        self._lock = threading.RLock()
        self.closed = False
        self.rerenders = 0  # frames rendered again (the read-back check); see the module docstring

    def _renderer(self, name: str, height: int, width: int) -> Any:
        """This thread's renderer (made on first use); called with the lock held."""
        if self.closed:
            raise SimError(f"cannot render the {name!r} camera: the MuJoCo environment is closed")
        key = (threading.get_ident(), name, int(height), int(width))
        if key not in self._renderers:
            alive = {t.ident for t in threading.enumerate()}
            for old in [k for k in self._renderers if k[0] not in alive]:
                self._renderers.pop(old).close()  # released after its last frame: closable from here
            self._renderers[key] = make_renderer(self.model, height, width)
        return self._renderers[key]

    def rgb(self, data: Any, camera: str, height: int, width: int, option: Any = None) -> np.ndarray:
        """RGB uint8 (height, width, 3) of ``camera`` in the state ``data``.

        Raises:
            SimError: the pool is closed; no offscreen OpenGL context; no read-back in ``retries + 1`` tries.
        """
        with self._lock:
            r = self._renderer(camera, height, width)
            return self._checked(r, data, camera, option, np.uint8, (height, width, 3), RGB_SENTINEL,
                                 lambda out: bool((out == RGB_SENTINEL).all()))

    def depth(self, data: Any, camera: str, height: int, width: int, option: Any = None) -> np.ndarray:
        """Depth float32 (height, width) [m] along ``camera``'s axis in the state ``data`` (errors as :meth:`rgb`)."""
        with self._lock:
            r = self._renderer(camera, height, width)
            r.enable_depth_rendering()
            try:
                return self._checked(r, data, camera, option, np.float32, (height, width), np.nan,
                                     lambda out: bool(np.isnan(out).any()))
            finally:
                r.disable_depth_rendering()

    def _checked(self, r: Any, data: Any, camera: str, option: Any, dtype: Any, shape: tuple[int, ...],
                 sentinel: float, unread) -> np.ndarray:
        for attempt in range(self.retries + 1):
            out = np.full(shape, sentinel, dtype)
            r.update_scene(data, camera=camera, scene_option=option)
            r.render(out=out)
            if not unread(out):
                return out
            self.rerenders += 1
            log.warning("MuJoCo's read-back of the %r camera returned no image (try %d of %d); rendering again",
                        camera, attempt + 1, self.retries + 1)
        raise SimError(f"MuJoCo rendered no {camera!r} image in {self.retries + 1} tries (the read-back left its "
                       f"sentinel: no current OpenGL context?) with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}")

    def close(self) -> None:
        """Free every renderer now (after a frame in progress); idempotent. Rendering afterwards is a SimError."""
        with self._lock:
            renderers, self._renderers, self.closed = list(self._renderers.values()), {}, True
            for r in renderers:
                r.close()  # make_renderer's close never raises
