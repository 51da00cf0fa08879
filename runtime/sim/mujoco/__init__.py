"""The MuJoCo physics engine of the simulator (issue 17): scenes, environment, tactile optics.

MuJoCo chooses its OpenGL backend when it is first imported, from ``MUJOCO_GL``; importing
this package first makes it offscreen EGL unless the user chose another
(:mod:`~vitac.runtime.sim.mujoco.mj`).
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
