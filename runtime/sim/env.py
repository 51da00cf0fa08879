"""The simulated tracing environment: YuMi kinematics + world + simulated robot + cameras.

:class:`SimEnvironment` builds everything one simulated episode needs and keeps them in
step. At construction (and :meth:`~SimEnvironment.reset`) it samples the object's layout
from the seed, solves IK so that the left TCP holds the end at ``p_0`` and the right TCP
pinches the object at the start arc length, and puts the robot at rest there, grippers
closed on the object. Then the caller (the tracing controller, the scripted expert) drives
``env.robot`` through the :class:`~vitac.runtime.robot.Robot` interface, reads
``env.cameras`` through the :class:`~vitac.runtime.camera.Camera` interface, and calls
:meth:`~SimEnvironment.step_servo` once per servo period: the robot tracks its commands for
one period, forward kinematics gives the TCP poses, and the world's mechanics advance
(joint-limit commands become a ``joint_limit`` collision). Same seed, same commands ->
identical truth and images.
"""
from __future__ import annotations

import numpy as np

from vitac.runtime.errors import SimError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.sim.cameras import SimCamera
from vitac.runtime.sim.objects import ObjectPreset, get_preset
from vitac.runtime.sim.robot import SimRobot
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.sim.truth import SimTruth
from vitac.runtime.sim.world import TracingWorld
from vitac.runtime.spaces import ARMS
from vitac.runtime.tactile import TactilePad

__all__ = ["SimEnvironment", "SLIDING_ARM", "HOLDING_ARM"]

#: the arm that slides along the object (carries the tactile sensor) and the one holding p_0.
SLIDING_ARM, HOLDING_ARM = "right", "left"
#: gripper opening of a staged scene (before the pre-trace grasps) [m]
STAGED_OPENING_M = 0.02


class SimEnvironment:
    """World, robot and cameras of one simulated tracing episode.

    Args:
        object_name: preset name (or an :class:`ObjectPreset`).
        seed: episode seed.
        config: simulator configuration (default :class:`SimConfig`).
        kinematics: YuMi kinematics to share (default: a new :class:`YumiKinematics`).

    Attributes:
        config, preset, kinematics, world, robot: the parts.
        cameras: ``{"top": SimCamera, "tactile": SimCamera}``.
        pad: the tactile sensing region at the tactile image size (store it in episode
            metadata so labels use the same ``p2m``).
        transform_pad_to_tcp: (4, 4) right pad in the right TCP frame (the kinematics').
        q_start: (14,) start joint positions [rad].

    Raises:
        SimError: unknown object, or IK cannot reach the start poses (names the residual).
    """

    def __init__(self, object_name: str | ObjectPreset = "shoelace", seed: int = 0, config: SimConfig | None = None,
                 kinematics: YumiKinematics | None = None):
        self.config = config if config is not None else SimConfig()
        self.preset = get_preset(object_name) if isinstance(object_name, str) else object_name
        self.kinematics = kinematics if kinematics is not None else YumiKinematics()
        self.transform_pad_to_tcp = self.kinematics.transform_pad_to_tcp(SLIDING_ARM)
        self.world = TracingWorld(self.preset, self.config, seed, transform_pad_to_tcp=self.transform_pad_to_tcp)
        kin = self.kinematics
        self.robot = SimRobot(kin.lower, kin.upper, kin.velocity_limit, kin.ready_posture(),
                              gripper0=np.zeros(2), config=self.config.robot)
        cfg = self.config
        self.cameras: dict[str, SimCamera] = {
            "top": SimCamera("top", self.world.render_top, lambda: self.world.time_s,
                             delay_s=cfg.top_camera_delay_s, stamp=cfg.camera_stamp),
            "tactile": SimCamera("tactile", self.world.render_tactile, lambda: self.world.time_s,
                                 delay_s=cfg.tactile_camera_delay_s, stamp=cfg.camera_stamp),
        }
        self.reset(seed)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int, staged: bool = False) -> None:
        """New episode: new layout from ``seed``, robot at rest at the start grasp, t = 0.

        ``staged``: the robot at rest in its ready posture instead, grippers open
        (:data:`STAGED_OPENING_M`), the object lying ready to be grasped at the start poses
        (a pre-trace moves there, closes and confirms contact).

        Raises:
            SimError: IK cannot reach a start pose.
        """
        self.seed = int(seed)
        self.world.reset(self.seed)
        kin = self.kinematics
        targets = self.world.start_tcp_poses()
        result = kin.solve_ik(targets, kin.ready_posture())
        if not result.success:
            raise SimError(f"IK cannot reach the start poses for seed {seed} (position error "
                           f"{result.position_error_m * 1e3:.2f} mm, rotation error {result.rotation_error_rad:.4f} rad); "
                           f"check SimConfig.p0_m / start_arc_length_m")
        self.q_start = result.q.copy()
        grip = np.full(2, self.preset.thickness_m)
        self.robot.reset(self.q_start, grip, time_s=0.0)
        self.robot.command_grippers(np.zeros(2))  # squeeze: the fingers stop on the object
        self.robot.set_gripper_obstruction(grip)
        self.world.sync(kin.forward(self.q_start), grip)
        if staged:
            q_home, opening = kin.ready_posture(), np.full(2, STAGED_OPENING_M)
            self.robot.reset(q_home, opening, time_s=0.0)
            self.robot.command_grippers(opening)
            self.robot.set_gripper_obstruction(np.zeros(2))
            self.world.stage(kin.forward(q_home), opening)
        for cam in self.cameras.values():
            cam.reset()

    def step_servo(self) -> None:
        """Advance the robot and the world by one servo period."""
        state = self.robot.step()
        for v in self.robot.take_violations():
            if v.kind == "position":
                self.world.report_collision("joint_limit", str(v))
        self.world.step(self.robot.servo_period, self.kinematics.forward(state.joint_positions), state.gripper)
        truth_holding = self.world.holding
        thickness = self.preset.thickness_m
        if self.world.staged:  # fingers close on the object only where it lies
            self.robot.set_gripper_obstruction(np.zeros(2))
        else:
            self.robot.set_gripper_obstruction(np.array([thickness, thickness if truth_holding else 0.0]))

    def step_for(self, duration_s: float) -> None:
        """Step the servo loop for ``duration_s`` [s] (rounded to whole servo periods) with the current commands."""
        for _ in range(max(0, int(round(duration_s / self.robot.servo_period)))):
            self.step_servo()

    # ------------------------------------------------------------------ views
    @property
    def time_s(self) -> float:
        """Sim time [s]."""
        return self.world.time_s

    @property
    def servo_period(self) -> float:
        """Servo period [s]."""
        return self.robot.servo_period

    def truth(self) -> SimTruth:
        """Ground truth now."""
        return self.world.truth()

    @property
    def pad(self) -> TactilePad:
        """Tactile sensing region at the rendered tactile image size."""
        return self.config.pad

    @property
    def p0(self) -> np.ndarray:
        """The fixed point ``p_0`` (3,) [m] (the holding TCP)."""
        return self.world.p0

    @property
    def nominal_direction(self) -> np.ndarray:
        """Unit nominal tracing direction (3,) (the object's true direction deviates, seeded)."""
        return self.world.nominal_direction

    def start_tcp_poses(self) -> dict[str, np.ndarray]:
        """arm -> start ``transform_tcp_to_world`` (4, 4) of this episode."""
        return self.world.start_tcp_poses()

    def tcp_poses(self) -> dict[str, np.ndarray]:
        """arm -> current ``transform_tcp_to_world`` (4, 4) (from the measured joints)."""
        return self.kinematics.forward(self.robot.read_state().joint_positions)

    def ee_pose(self) -> np.ndarray:
        """(14,) both TCP poses ``x y z qw qx qy qz`` now (spaces layout)."""
        return self.kinematics.ee_pose(self.robot.read_state().joint_positions)

    def tactile_reference(self) -> np.ndarray:
        """A tactile frame of the untouched gel (reference for contact extraction)."""
        return self.world.tactile_reference()

    def close(self) -> None:
        """Nothing to release (the MuJoCo engine's ``close`` frees its renderers); idempotent."""

    def describe(self) -> dict:
        """Episode facts for metadata: object, seed, pad, layout deviations, config."""
        lay = self.world.layout
        return {"object": self.preset.name, "object_kind": self.preset.kind, "seed": self.seed,
                "length_m": self.preset.length_m, "p0": lay.p0.tolist(), "direction": lay.direction.tolist(),
                "yaw_rad": lay.yaw_rad, "pitch_rad": lay.pitch_rad, "pad": self.pad.model_dump(),
                "arms": list(ARMS), "sliding_arm": SLIDING_ARM, "holding_arm": HOLDING_ARM}
