"""Lazy import of the ``mujoco`` package (the ``sim`` extra) with an offscreen GL backend chosen first.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is imported: rendering offscreen
on a machine with no display needs ``egl`` (Mesa: Debian's ``libegl1``, ``libegl-mesa0``,
``libgl1-mesa-dri``; ``make system-deps`` installs them) or ``osmesa`` (``libosmesa6``).
:func:`load_mujoco` sets ``MUJOCO_GL=egl`` unless the user chose one (the backend cannot
change after the import, so a failure to render names both fixes).
"""
from __future__ import annotations

import os
import sys
from typing import Any

from vitac.runtime.errors import SimError
from vitac.runtime.sim.mujoco.config import MUJOCO_EXTRA_HINT

__all__ = ["load_mujoco", "make_renderer"]

_RENDERER: Any = None


def load_mujoco() -> Any:
    """The ``mujoco`` module.

    Raises:
        SimError: it is not installed (names the extra).
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
    except ImportError as exc:
        raise SimError(f"{MUJOCO_EXTRA_HINT} ({exc})") from None
    return mujoco


def _release_context(renderer: Any) -> None:
    """Unbind ``renderer``'s EGL context from this thread (other backends: nothing to do)."""
    egl = sys.modules.get("mujoco.egl")  # imported by mujoco when it chose the EGL backend
    if egl is None or not isinstance(getattr(renderer, "_gl_context", None), egl.GLContext):
        return
    if egl.EGL_DISPLAY is not None:
        egl.EGL.eglMakeCurrent(egl.EGL_DISPLAY, egl.EGL.EGL_NO_SURFACE, egl.EGL.EGL_NO_SURFACE, egl.EGL.EGL_NO_CONTEXT)


def make_renderer(model: Any, height: int, width: int) -> Any:
    """A ``mujoco.Renderer`` of ``height`` x ``width`` [px].

    Raises:
        SimError: no offscreen OpenGL context (names the packages and ``MUJOCO_GL``).
    """
    mujoco = load_mujoco()
    global _RENDERER
    if _RENDERER is None:
        class _Renderer(mujoco.Renderer):
            """A renderer that leaves no OpenGL context bound to the thread when it returns.

            With EGL (Mesa) a context stays bound to the thread that made it current, even
            after that thread ends: closing it from any other thread is then ``EGL_BAD_ACCESS``
            and its GL memory leaks (every evaluation trial renders in its own thread).
            Released after construction and after every frame, any thread can close it;
            ``render`` makes it current again first.
            """

            def __init__(self, *args: Any, **kwargs: Any) -> None:
                super().__init__(*args, **kwargs)
                _release_context(self)

            def render(self, *, out: Any = None) -> Any:
                try:
                    return super().render(out=out)
                finally:
                    _release_context(self)

            def close(self) -> None:
                try:
                    super().close()
                except Exception:  # noqa: BLE001 - the EGL/OpenGL error types depend on the backend
                    pass

        _RENDERER = _Renderer
    try:
        return _RENDERER(model, height=int(height), width=int(width))
    except Exception as exc:  # EGL/OSMesa failures surface as several exception types
        raise SimError(f"MuJoCo cannot render offscreen with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {exc}. "
                       f"Install libegl1 libegl-mesa0 libgl1-mesa-dri (make system-deps) or set MUJOCO_GL=osmesa "
                       f"with libosmesa6") from None
