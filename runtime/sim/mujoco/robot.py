"""The YuMi in MuJoCo behind the :class:`~vitac.runtime.robot.Robot` interface.

:class:`MujocoRobot` reads the measured state from ``MjData`` (arm joint positions and
velocities, gripper openings = the sum of each gripper's two finger half-openings) and turns
commands into actuator controls, once per physics step (:meth:`MujocoRobot.apply_controls`):

- arm joints: the ``position`` actuator's set-point is the commanded position advanced by the
  commanded velocity over the time since the command, ``q_cmd + dq_cmd (t - t_cmd)``, the
  ``velocity`` actuator's the commanded velocity; torque
  ``kp (q_cmd + dq_cmd t - q) + kv (dq_cmd - dq)`` (:mod:`~vitac.runtime.sim.mujoco.scene`);
- fingers: a force-limited position law on each finger's half opening ``h`` [m] toward a
  target ramped at ``finger_speed_m_s`` to half the commanded opening,
  ``F = clip(k_p (h* - h) - k_v dh, -F_grip, F_open)`` [N]: a finger pressing on the object
  squeezes it with exactly ``grip_force_n`` once the target has passed the object's surface
  (the YuMi smart gripper closes to a force; ``motor`` actuators apply it).

Command checking (limits, violations) is :class:`~vitac.runtime.sim.robot.SimRobot`'s; the
clock is the physics time.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from vitac.runtime.robot import RobotState
from vitac.runtime.sim.mujoco.config import MujocoConfig
from vitac.runtime.sim.mujoco.scene import finger_joint_names
from vitac.runtime.sim.robot import SimRobot
from vitac.runtime.sim.sim_config import SimRobotConfig
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS

__all__ = ["MujocoRobot"]


class MujocoRobot(SimRobot):
    """14 position-servoed joints and two force-driven grippers of a MuJoCo model.

    Args:
        model, data: the compiled scene (``mujoco.MjModel``, ``mujoco.MjData``).
        lower, upper, velocity_limit: (14,) joint limits [rad], [rad/s].
        q0: (14,) initial joint positions [rad].
        config: servo rate and gripper limits (shared with the geometric robot).
        engine: the MuJoCo engine settings (gains, grip force).
    """

    def __init__(self, model: Any, data: Any, lower: np.ndarray, upper: np.ndarray, velocity_limit: np.ndarray,
                 q0: np.ndarray, config: SimRobotConfig | None = None, engine: MujocoConfig | None = None):
        self.model, self.data = model, data
        self.engine = engine if engine is not None else MujocoConfig()
        self._qadr = np.array([model.joint(n).qposadr[0] for n in ARM_JOINT_NAMES])
        self._vadr = np.array([model.joint(n).dofadr[0] for n in ARM_JOINT_NAMES])
        self._act_pos = np.array([model.actuator(f"pos_{n}").id for n in ARM_JOINT_NAMES])
        self._act_vel = np.array([model.actuator(f"vel_{n}").id for n in ARM_JOINT_NAMES])
        fingers = [j for arm in ARMS for j in finger_joint_names(arm)]
        self._fq = np.array([model.joint(j).qposadr[0] for j in fingers])
        self._fv = np.array([model.joint(j).dofadr[0] for j in fingers])
        self._fact = np.array([model.actuator(f"motor_{j}").id for j in fingers])
        self._t_cmd = 0.0
        super().__init__(lower, upper, velocity_limit, q0, gripper0=np.zeros(2), config=config)

    # ------------------------------------------------------------------ state
    def reset(self, q0: np.ndarray, gripper0: np.ndarray, time_s: float = 0.0) -> None:
        """Commands at rest at ``q0`` [rad], gripper targets ``gripper0`` [m]; the physics state is the environment's."""
        super().reset(q0, gripper0, time_s)
        self._h_target = np.repeat(0.5 * self._g_cmd, 2)
        self._t_cmd = float(time_s)

    @property
    def time_s(self) -> float:
        """Physics time [s]."""
        return float(self.data.time) if hasattr(self, "data") else 0.0

    @time_s.setter
    def time_s(self, value: float) -> None:  # SimRobot.reset sets it; the physics clock is the data's
        pass

    def joint_positions(self) -> np.ndarray:
        """(14,) measured arm joint positions [rad]."""
        return self.data.qpos[self._qadr].copy()

    def finger_half_openings(self) -> np.ndarray:
        """(4,) finger half openings [m]: left a, left b, right a, right b."""
        return self.data.qpos[self._fq].copy()

    def openings(self) -> np.ndarray:
        """(2,) gripper openings (left, right) [m]."""
        h = self.data.qpos[self._fq]
        return np.array([h[0] + h[1], h[2] + h[3]])

    def commanded_openings(self) -> np.ndarray:
        """(2,) commanded gripper openings (left, right) [m]."""
        return self._g_cmd.copy()

    def read_state(self) -> RobotState:
        """Measured joints, velocities and openings from the physics, stamped with the physics time."""
        return RobotState(timestamp=self.time_s, joint_positions=self.joint_positions(),
                          joint_velocities=self.data.qvel[self._vadr].copy(), gripper=self.openings(), connected=True)

    def command_joints(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> np.ndarray:
        """:meth:`SimRobot.command_joints` (limits checked, violations recorded), stamped for the interpolation."""
        out = super().command_joints(positions, velocities)
        self._t_cmd = self.time_s
        return out

    def set_gripper_obstruction(self, min_openings: np.ndarray) -> None:
        """No-op: in MuJoCo the object itself stops the fingers."""

    # ------------------------------------------------------------------ control
    def apply_controls(self, dt: float) -> None:
        """Set every actuator's control for the next physics step of ``dt`` [s] (module docstring)."""
        d, e = self.data, self.engine
        lead = max(0.0, self.time_s - self._t_cmd)
        d.ctrl[self._act_pos] = np.clip(self._q_cmd + self._dq_cmd * lead, self.lower, self.upper)
        d.ctrl[self._act_vel] = self._dq_cmd
        goal = np.repeat(0.5 * self._g_cmd, 2)
        step = e.finger_speed_m_s * dt
        self._h_target = self._h_target + np.clip(goal - self._h_target, -step, step)
        h, dh = d.qpos[self._fq], d.qvel[self._fv]
        force = e.finger_kp_n_m * (self._h_target - h) - e.finger_kv_ns_m * dh
        d.ctrl[self._fact] = np.clip(force, -e.grip_force_n, e.open_force_n)

    def step(self, dt: float | None = None) -> RobotState:
        """Not used: the environment steps the physics (:meth:`MujocoEnvironment.step_servo`)."""
        return self.read_state()
