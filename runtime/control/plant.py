"""What the tracing controller drives: a robot, its two cameras, and a clock (sim or hardware).

A :class:`Plant` bundles the :class:`~vitac.runtime.robot.Robot`, the ``top`` and ``tactile``
streams and the clock the loop runs on, so the controller's loop is one piece of code for
the simulator and the real YuMi (openpi's "the loop owns only the loop"):

- :class:`SimPlant` wraps :class:`vitac.runtime.sim.env.SimEnvironment`: its clock is the
  simulator's, :meth:`Plant.advance` steps the world one servo period, a new scene is laid
  out per trace, and the ground truth is available for recording and outcomes;
- :class:`HardwarePlant` wraps any robot backend (:class:`~vitac.runtime.robots.egm.EgmRobot`)
  and cameras (:mod:`vitac.runtime.capture`) on ``time.monotonic``; each camera runs a
  latest-frame thread.
"""
from __future__ import annotations

import abc
import threading
import time
from typing import Any

import numpy as np

from vitac.runtime.camera import Camera, Frame
from vitac.runtime.capture import LatestFrameCapture
from vitac.runtime.robot import Robot

__all__ = ["Plant", "SimPlant", "HardwarePlant"]


class Plant(abc.ABC):
    """The robot side of the loop.

    Attributes:
        robot: the robot backend.
        sim: True for the simulator (ground truth available).
        object_name: what is traced (preset name in sim, the user's label on hardware).
        object_kind: ``1d`` or ``2d``.
        lock: held while the world advances or is read (the simulator is not thread-safe).
    """

    robot: Robot
    sim: bool = False
    object_name: str = "unknown"
    object_kind: str = "1d"

    def __init__(self) -> None:
        self.lock = threading.RLock()

    @abc.abstractmethod
    def now(self) -> float:
        """The loop's clock [s]."""

    @abc.abstractmethod
    def begin(self, seed: int, object_label: str | None = None, staged: bool = False,
              keep_scene: bool = False) -> None:
        """Prepare a trace (sim: lay out a fresh scene and grasp it)."""

    @abc.abstractmethod
    def read_frames(self) -> dict[str, Frame | None]:
        """The newest ``top`` and ``tactile`` frames."""

    def advance(self) -> None:
        """After each servo command: the simulator steps one period; hardware does nothing."""

    def truth(self) -> Any | None:
        """Simulator ground truth now (a ``SimTruth``), None on hardware."""
        return None

    def tactile_reference(self) -> Any | None:
        """An untouched-gel tactile frame for contact extraction, if the plant has one."""
        return None

    def start_posture(self) -> np.ndarray | None:
        """The joint posture a pre-trace moves to [rad] (14,), None = the configured one."""
        return None

    def close(self) -> None:
        """Release robot and cameras; idempotent."""


class SimPlant(Plant):
    """The embedded simulator as a plant.

    Args:
        object: object preset name (``cable``).
        seed: seed of the first scene.
        sim_config: a :class:`~vitac.runtime.sim.sim_config.SimConfig` (None = defaults).
        kinematics: the YuMi kinematics to share with the controller (None = build one).
    """

    sim = True

    def __init__(self, object: str = "cable", seed: int = 0, sim_config: Any = None, kinematics: Any = None):
        super().__init__()
        from vitac.runtime.sim.objects import get_preset

        self.object_name = get_preset(object).name  # SimError on an unknown name, before anything is built
        self.object_kind = get_preset(object).kind
        self.sim_config, self.kinematics = sim_config, kinematics
        self.env = None
        self.seed = int(seed)
        self.begin(seed)

    def begin(self, seed: int, object_label: str | None = None, staged: bool = False,
              keep_scene: bool = False) -> None:
        """A fresh scene for ``seed``; ``object_label`` selects another preset when it names one.

        ``staged``: the robot in its ready posture, grippers open, the object waiting to be
        grasped (a pre-trace follows). ``keep_scene``: continue in the current scene (the
        pre-trace just grasped the object); nothing is reset.
        """
        if keep_scene and self.env is not None:
            return
        from vitac.runtime.errors import SimError
        from vitac.runtime.sim.env import SimEnvironment
        from vitac.runtime.sim.objects import get_preset

        name = self.object_name
        if object_label:
            try:
                name = get_preset(object_label).name
            except SimError:  # a free-form label, not a preset: keep the configured object
                name = self.object_name
        with self.lock:
            if self.env is None or name != self.env.preset.name:
                make = SimEnvironment
                if getattr(self.sim_config, "engine", "geometric") == "mujoco":  # SimConfig.engine
                    from vitac.runtime.sim.mujoco.env import MujocoEnvironment as make
                old, self.env = self.env, make(name, seed=seed, config=self.sim_config, kinematics=self.kinematics)
                if old is not None:  # only once the new one stands: a failed build keeps the old scene
                    old.close()
                self.kinematics = self.env.kinematics
                if staged:
                    self.env.reset(seed, staged=True)
            else:
                self.env.reset(seed, staged=staged)
            self.robot = self.env.robot
            self.object_name, self.object_kind = name, get_preset(name).kind
            self.seed = int(seed)

    def now(self) -> float:
        return float(self.env.time_s)

    def read_frames(self) -> dict[str, Frame | None]:
        with self.lock:
            return {name: cam.read() for name, cam in self.env.cameras.items()}

    def advance(self) -> None:
        with self.lock:
            self.env.step_servo()

    def truth(self) -> Any:
        with self.lock:
            return self.env.truth()

    def tactile_reference(self) -> Any:
        return self.env.tactile_reference()

    def start_posture(self) -> np.ndarray | None:
        return self.env.q_start.copy()

    def close(self) -> None:
        """Free the simulator's renderers (MuJoCo: now, not at a garbage collection); idempotent."""
        with self.lock:
            if self.env is not None:
                self.env.close()


class HardwarePlant(Plant):
    """A real robot and cameras on the monotonic clock.

    Args:
        robot: the backend (connected here).
        cameras: ``{"top": Camera, "tactile": Camera}``.
        object_name: default label of what is traced.
        object_kind: ``1d`` or ``2d``.
        first_frame_timeout_s: how long to wait for each camera's first frame [s].
    """

    sim = False

    def __init__(self, robot: Robot, cameras: dict[str, Camera], object_name: str = "unknown",
                 object_kind: str = "1d", first_frame_timeout_s: float = 2.0):
        super().__init__()
        self.robot, self.object_name, self.object_kind = robot, object_name, object_kind
        self.captures = {name: LatestFrameCapture(cam) for name, cam in cameras.items()}
        self.robot.connect()
        for cap in self.captures.values():
            cap.start()
        for cap in self.captures.values():  # the first frames, so a start right away can check contact
            cap.wait_for_frame(timeout=first_frame_timeout_s)

    def now(self) -> float:
        return time.monotonic()

    def begin(self, seed: int, object_label: str | None = None, staged: bool = False,
              keep_scene: bool = False) -> None:
        """A run begins from the measured state: the robot's command reference is re-anchored there.

        Raises:
            ControllerError: no fresh robot feedback (the run is refused, nothing moves).
        """
        self.robot.reanchor()
        if object_label:
            self.object_name = object_label

    def read_frames(self) -> dict[str, Frame | None]:
        return {name: cap.latest() for name, cap in self.captures.items()}

    def close(self) -> None:
        for cap in self.captures.values():
            cap.stop()
        self.robot.close()
