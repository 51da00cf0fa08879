"""Shared helpers for the controller tests: simple policies and fault-injecting wrappers."""
from __future__ import annotations

import dataclasses

import numpy as np

from vitac.runtime.camera import Camera, Frame
from vitac.runtime.control import build_sim_controller
from vitac.runtime.policy_base import Policy, PolicyOutput
from vitac.runtime.robot import Robot, RobotState

IMAGE = 64
TACTILE = 96  # contact extraction wants >= 96 px


class HoldPolicy(Policy):
    """Cartesian policy that asks to stay where the arms are (state as action), completion from a ramp.

    ``drift`` (3,) [m/s] moves the right TCP; ``nan_after`` / ``raise_after`` calls inject bad outputs.
    """

    state_space = "cartesian"
    fps = 30.0

    def __init__(self, k: int = 20, drift=(0.0, 0.0, 0.0), completion=0.0, nan_after: int | None = None,
                 raise_after: int | None = None, target_right: np.ndarray | None = None):
        self.chunk_size, self.drift, self.completion = k, np.asarray(drift, float), completion
        self.nan_after, self.raise_after, self.target_right = nan_after, raise_after, target_right
        self.calls = 0

    def predict(self, state, top, tactile):
        self.calls += 1
        if self.raise_after is not None and self.calls > self.raise_after:
            raise RuntimeError("CUDA error: an illegal memory access was encountered")
        a = np.repeat(np.asarray(state, float)[None], self.chunk_size, axis=0)
        a[:, 7:10] += self.drift[None] * (np.arange(self.chunk_size)[:, None] + 1) / self.fps
        if self.target_right is not None:
            a[:, 7:10] = self.target_right
        if self.nan_after is not None and self.calls > self.nan_after:
            a[3, 8] = np.nan
        comp = np.full(self.chunk_size, float(self.completion))
        return PolicyOutput(a, comp)


def sim_controller(tmp_path, policy=None, **kw):
    """A simulated-clock controller with 64 px top and 96 px tactile images."""
    cfg = kw.pop("config", {})
    return build_sim_controller(kw.pop("object", "cable"), model=policy, episodes_dir=tmp_path,
                                realtime=kw.pop("realtime", False), config=cfg, image_size=IMAGE,
                                tactile_size=TACTILE, **kw)


class WrappedRobot(Robot):
    """Delegates to a robot; after ``after`` reads it reports a broken state (link loss / limit breach)."""

    def __init__(self, inner: Robot, after: int, mode: str):
        self.inner, self.after, self.mode, self.reads = inner, after, mode, 0
        self.servo_period = inner.servo_period

    def read_state(self) -> RobotState:
        s = self.inner.read_state()
        self.reads += 1
        if self.reads <= self.after:
            return s
        if self.mode == "link":
            return dataclasses.replace(s, connected=False)
        if self.mode != "limit":
            return s
        q = s.joint_positions.copy()
        q[9] = 10.0  # far past any YuMi limit
        return dataclasses.replace(s, joint_positions=q)

    def command_joints(self, positions, velocities=None):
        if self.mode == "command" and self.reads > self.after:
            from vitac.runtime.robots.egm import LinkError

            raise LinkError("EGM right arm: cannot send (socket closed)")
        return self.inner.command_joints(positions, velocities)

    def command_grippers(self, openings):
        return self.inner.command_grippers(openings)


class WrappedCamera(Camera):
    """Delegates to a camera; after ``after`` reads it goes stale, frozen or blank (no contact)."""

    def __init__(self, inner: Camera, after: int, mode: str, blank: np.ndarray | None = None):
        self.inner, self.after, self.mode, self.blank, self.reads = inner, after, mode, blank, 0
        self.name = inner.name
        self._held: Frame | None = None
        self._rng = np.random.default_rng(0)

    def read(self) -> Frame:
        f = self.inner.read()
        self.reads += 1
        if self.reads <= self.after:
            self._held = f
            return f
        if self.mode == "stale":
            return self._held
        if self.mode == "frozen":
            return Frame(self._held.image, f.timestamp, f.index)
        noise = self._rng.integers(-2, 3, self.blank.shape)  # a live sensor: never byte-identical
        return Frame(np.clip(self.blank.astype(int) + noise, 0, 255).astype(np.uint8), f.timestamp, f.index)

    def reset(self) -> None:
        self.inner.reset()
