"""The MuJoCo tracing environment: the same interface as :class:`~vitac.runtime.sim.env.SimEnvironment`.

:class:`MujocoEnvironment` compiles the scene once per object and configuration
(:mod:`~vitac.runtime.sim.mujoco.scene`, :mod:`~vitac.runtime.sim.mujoco.objects`) and, per
episode, lays the object out from the seed exactly where the geometric engine would (its
:class:`~vitac.runtime.sim.world.TracingWorld` is kept as the layout oracle: ``p_0`` jitter,
true direction, heap, start poses), solves IK to the start poses as ``SimEnvironment``
does, closes the grippers on the object and lets it settle. Then the caller drives
``env.robot`` (:class:`~vitac.runtime.sim.mujoco.robot.MujocoRobot`), reads ``env.cameras``
(``top``: the scene's top camera; ``tactile``: the pad's depth camera through the
GelSight-like optics of :mod:`~vitac.runtime.sim.mujoco.tactile_optics`) and calls
:meth:`MujocoEnvironment.step_servo` once per 4 ms servo period (``round(period /
timestep)`` physics steps). Outcomes come from the physical state
(:mod:`~vitac.runtime.sim.mujoco.tracker`). Same seed, same commands -> the same episode
(MuJoCo is deterministic on one machine and build).
"""
from __future__ import annotations

import numpy as np

from vitac.runtime.errors import SimError
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.sim.cameras import SimCamera
from vitac.runtime.sim.env import HOLDING_ARM, SLIDING_ARM, STAGED_OPENING_M
from vitac.runtime.sim.mujoco.config import MujocoConfig
from vitac.runtime.sim.mujoco.mj import load_mujoco
from vitac.runtime.sim.mujoco.objects import (ROD_NAME, chain_qpos, hem_spec, layout_rod, rod_equality_xml,
                                              rod_geom_name, rod_spec, rod_xml, stage_equality_xml)
from vitac.runtime.sim.mujoco.renderers import RendererPool
from vitac.runtime.sim.mujoco.robot import MujocoRobot
from vitac.runtime.sim.mujoco.scene import build_scene_xml, tcp_body_name
from vitac.runtime.sim.mujoco.tactile_optics import GelSightOptics, reference_image, render_gelsight
from vitac.runtime.sim.mujoco.tactile_surface import PadCamera, relief_map, shear_field
from vitac.runtime.sim.mujoco.tracker import RodTruthTracker
from vitac.runtime.sim.objects import ObjectPreset, get_preset
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.sim.truth import SimTruth
from vitac.runtime.sim.world import TracingWorld
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS
from vitac.runtime.tactile import TactilePad

__all__ = ["MujocoEnvironment"]


class MujocoEnvironment:
    """Physics, robot, cameras and truth of one MuJoCo tracing episode.

    Args:
        object_name: preset name (or an :class:`ObjectPreset`): 1D presets are elastic rods
            (:mod:`.objects`), 2D ones the flex cloth of :mod:`.cloth`.
        seed: episode seed.
        config: the shared simulator configuration (geometry, sensors, thresholds).
        kinematics: YuMi kinematics to share (IK of the start poses).
        engine: MuJoCo engine settings (default :class:`MujocoConfig`).

    Attributes:
        config, engine, preset, kinematics, robot, cameras, pad, transform_pad_to_tcp,
        q_start, model, data: as :class:`~vitac.runtime.sim.env.SimEnvironment`, plus the
        MuJoCo model and data.

    Raises:
        SimError: an unknown object, ``mujoco`` missing (names the extra), IK cannot reach
            the start poses.
    """

    def __init__(self, object_name: str | ObjectPreset = "cable", seed: int = 0, config: SimConfig | None = None,
                 kinematics: YumiKinematics | None = None, engine: MujocoConfig | None = None):
        mujoco = load_mujoco()
        self._mj = mujoco
        self.config = config if config is not None else SimConfig()
        self.engine = engine if engine is not None else MujocoConfig()
        self.preset = get_preset(object_name) if isinstance(object_name, str) else object_name
        self.kinematics = kinematics if kinematics is not None else YumiKinematics()
        self.transform_pad_to_tcp = self.kinematics.transform_pad_to_tcp(SLIDING_ARM)
        self._layout = TracingWorld(self.preset, self.config, seed, transform_pad_to_tcp=self.transform_pad_to_tcp)
        xml = self._scene_xml()
        try:
            self.model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as exc:
            raise SimError(f"the MuJoCo scene for {self.preset.name!r} does not compile: {exc}") from None
        m = self.model
        self.data = mujoco.MjData(m)
        self.substeps = max(1, int(round(self.config.servo_period_s / self.engine.timestep_s)))
        m.opt.timestep = self.config.servo_period_s / self.substeps
        flex = lambda name: self._mj.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, name)  # noqa: E731
        contact_geoms: set[int] = set()
        if self.cloth is None:
            self._vbody = np.array([m.body(f"{ROD_NAME}_{i}").id for i in range(self.spec.vertices)])
            # the chain's joints: rod_0's free joint, then one ball joint per body up to rod_{N-1}
            self._vqadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._vbody[:-1]])
            contact_geoms = {m.geom(rod_geom_name(i)).id for i in range(self.spec.vertices - 1)}
            contact_flexes: set[int] = set()
            hold = "hold"
        else:
            self._flex = flex(f"{self.cloth.name}_hem")
            contact_flexes = {self._flex, flex(self.cloth.name)}
            hold = f"{self.cloth.name}_held"
        self._tcp_body = {arm: m.body(tcp_body_name(arm)).id for arm in ARMS}
        self._eq = {"hold": m.equality(hold).id, **{n: m.equality(n).id for n in ("stage_end", "stage_grasp")}}
        kin = self.kinematics
        self.robot = MujocoRobot(m, self.data, kin.lower, kin.upper, kin.velocity_limit, kin.ready_posture(),
                                 config=self.config.robot, engine=self.engine)
        self.tracker = RodTruthTracker(self.spec, self.config, self.engine, self._geom_roles(), contact_flexes,
                                       contact_geoms)
        pad = self.config.pad
        self.optics = GelSightOptics(pad_width_m=pad.width_m, noise_std=self.config.tactile_noise_std,
                                     gel_surface_distance_m=self.engine.tactile_camera_behind_m
                                     + self.engine.gel_indentation_m)
        self.renderers = RendererPool(m)
        self._pad_geom, self._tactile_cam = m.geom("pad_r_a").id, m.camera("tactile").id
        self._object_geoms, self._object_flexes = contact_geoms, contact_flexes
        self._rest_arc = self.spec.arc_of_vertex(np.arange(self.spec.vertices))
        self._relief_amplitude_m = self.engine.texture_relief_per_contrast_m * self.preset.texture_contrast
        self.steps = 0
        cfg = self.config
        self.cameras: dict[str, SimCamera] = {
            "top": SimCamera("top", self.render_top, lambda: self.time_s,
                             delay_s=cfg.top_camera_delay_s, stamp=cfg.camera_stamp),
            "tactile": SimCamera("tactile", self.render_tactile, lambda: self.time_s,
                                 delay_s=cfg.tactile_camera_delay_s, stamp=cfg.camera_stamp),
        }
        self.reset(seed)

    def _scene_xml(self) -> str:
        """The scene with the object: a rod (1D) or the flex cloth of :mod:`.cloth` (2D); sets ``spec``, ``cloth``."""
        pr, cfg = self.preset, self.config
        if pr.kind == "1d":
            self.cloth = None
            self.spec = rod_spec(pr)
            self._grasp_vertex = int(round(cfg.start_arc_length_m / self.spec.spacing_m))
            return build_scene_xml(cfg, self.engine, self.transform_pad_to_tcp, rod_xml(self.spec, self.engine.pinch_solimp),
                                   rod_equality_xml(self.spec, self._grasp_vertex))
        from vitac.runtime.sim.mujoco import cloth as cl

        self.cloth = cl.ClothSpec.from_preset(pr, taut_length_m=cfg.start_arc_length_m)
        c = self.cloth
        self.spec = hem_spec(pr, c.n_along, c.hem_thickness_m, c.mass_kg)
        self._grasp_vertex = int(round(cfg.start_arc_length_m / self.spec.spacing_m))
        stage = stage_equality_xml(f"{c.name}_0", f"{c.name}_{self._grasp_vertex * c.n_across}")
        xml = build_scene_xml(cfg, self.engine, self.transform_pad_to_tcp, "", stage)
        return cl.add_cloth_to_mjcf(xml, cl.cloth_sections(c, self._layout.layout, held_body=tcp_body_name("left")))

    def _object_points(self) -> np.ndarray:
        """(N, 3) the traced polyline now: rod vertices, or the cloth's hem from ``p_0`` [m]."""
        if self.cloth is None:
            return self.data.xpos[self._vbody]
        from vitac.runtime.sim.mujoco.cloth_state import hem_points

        return hem_points(self.model, self.data, self.cloth.name)

    def _geom_roles(self) -> dict[int, tuple[str, str]]:
        m = self.model
        roles: dict[int, tuple[str, str]] = {m.geom("table").id: ("table", ""), m.geom("body").id: ("body", "")}
        for g in range(m.ngeom):
            name = m.geom(g).name
            for arm in ARMS:
                if name.startswith(f"{arm}_"):
                    distal = name.endswith(("link_6", "gripper", "fingers"))
                    roles[g] = ("distal" if distal else "link", arm)
            if name.startswith("pad_"):
                arm = "left" if name.startswith("pad_l") else "right"
                roles[g] = (f"pad_{arm}", arm)
        return roles

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int, staged: bool = False) -> None:
        """New episode from ``seed``: layout, IK start, grippers closed on the object, settled, t = 0.

        ``staged``: the robot at rest in its ready posture, grippers open
        (:data:`~vitac.runtime.sim.env.STAGED_OPENING_M`), the object held in place at ``p_0``
        and at the start grasp point until both grippers close there.

        Raises:
            SimError: IK cannot reach a start pose.
        """
        mj, m, d = self._mj, self.model, self.data
        self.seed = int(seed)
        self._layout.reset(self.seed)
        kin = self.kinematics
        targets = self._layout.start_tcp_poses()
        result = kin.solve_ik(targets, kin.ready_posture())
        if not result.success:
            raise SimError(f"IK cannot reach the start poses for seed {seed} (position error "
                           f"{result.position_error_m * 1e3:.2f} mm); check SimConfig.p0_m / start_arc_length_m")
        self.q_start = result.q.copy()
        mj.mj_resetData(m, d)
        lay = self._layout.layout
        grasp = (targets[SLIDING_ARM] @ self.transform_pad_to_tcp)[:3, 3]
        if self.cloth is None:
            pts = layout_rod(self.spec, lay, grasp, self.config.start_arc_length_m)
            free, balls = chain_qpos(pts)
            d.qpos[self._vqadr[0]:self._vqadr[0] + 7] = free
            for adr, q in zip(self._vqadr[1:], balls):
                d.qpos[adr:adr + 4] = q
            grasp_point = pts[self._grasp_vertex]
        else:
            from vitac.runtime.sim.mujoco import cloth as cl

            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xC10]))
            verts = cl.heap_vertices(self.cloth, lay, rng)
            cl.place_cloth(m, d, self.cloth, verts)
            grasp_point = verts[self._grasp_vertex * self.cloth.n_across]
        r = self.spec.radius_m
        q0 = kin.ready_posture() if staged else self.q_start
        self._set_arm(q0)
        grip = np.full(2, STAGED_OPENING_M) if staged else np.array([0.0, 2 * r])
        self._set_fingers(grip)
        d.eq_active[self._eq["hold"]] = 0 if staged else 1
        d.eq_active[self._eq["stage_end"]] = 1 if staged else 0
        d.eq_active[self._eq["stage_grasp"]] = 1 if staged else 0
        m.eq_data[self._eq["hold"], 0:6] = 0.0
        m.eq_data[self._eq["stage_end"], 0:6] = np.r_[0.0, 0.0, 0.0, lay.p0]
        m.eq_data[self._eq["stage_grasp"], 0:6] = np.r_[0.0, 0.0, 0.0, grasp_point]
        self.robot.reset(q0, grip if staged else np.zeros(2))
        mj.mj_forward(m, d)
        self.tracker.reset(lay.p0, self.spec.arc_of_vertex(self._grasp_vertex), staged)
        settle_s = self.engine.settle_s if self.cloth is None else max(self.engine.settle_s, 0.5)  # cloth: cloth.settle
        for _ in range(int(round(settle_s / self.config.servo_period_s))):
            self._physics_period()
        d.time = 0.0
        self.robot.reset(q0, grip if staged else np.zeros(2))
        self.steps = 0
        self._update_truth()
        self.tracker.last_contact_s = 0.0
        for cam in self.cameras.values():
            cam.reset()

    def _set_arm(self, q: np.ndarray) -> None:
        for i, n in enumerate(ARM_JOINT_NAMES):
            self.data.qpos[self.model.joint(n).qposadr[0]] = q[i]

    def _set_fingers(self, openings: np.ndarray) -> None:
        for arm, g in zip(ARMS, openings):
            s = "l" if arm == "left" else "r"
            for f in ("a", "b"):
                self.data.qpos[self.model.joint(f"finger_{s}_{f}").qposadr[0]] = 0.5 * g

    def _physics_period(self) -> None:
        dt = self.model.opt.timestep
        for _ in range(self.substeps):
            self.robot.apply_controls(dt)
            self._mj.mj_step(self.model, self.data)

    def step_servo(self) -> None:
        """Advance the physics by one servo period with the robot's current commands."""
        for v in self.robot.take_violations():
            if v.kind == "position":
                self.tracker.report_collision("joint_limit", str(v))
        self._physics_period()
        self.steps += 1
        if not np.all(np.isfinite(self.data.qpos)):
            raise SimError(f"the MuJoCo simulation diverged at t = {self.time_s:.3f} s (seed {self.seed})")
        self._update_truth()

    def _update_truth(self) -> None:
        tr, d = self.tracker, self.data
        openings = self.robot.openings()
        tcp = self.tcp_poses()
        if tr.staged:
            starts = self._layout.start_tcp_poses()
            near = all(float(np.linalg.norm(tcp[a][:3, 3] - starts[a][:3, 3])) <= self.config.grasp_tolerance_m
                       for a in ARMS)
            limit = self.preset.thickness_m + self.config.grip_clearance_m
            # closed: the left at the end, the right commanded shut and pinching (a cloth's folds
            # may hold its fingers wider than the hem's thickness)
            closed = bool(openings[0] <= limit and self.robot.commanded_openings()[1] <= limit
                          and (openings[1] <= limit or tr.pad_contact))
            if near and closed and tr.collision is None:
                d.eq_active[self._eq["stage_end"]] = 0
                d.eq_active[self._eq["stage_grasp"]] = 0
                self.model.eq_data[self._eq["hold"], 0:6] = 0.0
                d.eq_active[self._eq["hold"]] = 1
                tr.grasped(self.time_s)
        tr.update(self.model, d, self._object_points(), self._pad_to_world(tcp), tcp, openings)
        if not tr.holding and not tr.staged and tr.event.startswith("left gripper"):
            d.eq_active[self._eq["hold"]] = 0

    def _pad_to_world(self, tcp: dict[str, np.ndarray] | None = None) -> np.ndarray:
        tcp = tcp if tcp is not None else self.tcp_poses()
        return tcp[SLIDING_ARM] @ self.transform_pad_to_tcp

    def step_for(self, duration_s: float) -> None:
        """Step the servo loop for ``duration_s`` [s] (whole servo periods) with the current commands."""
        for _ in range(max(0, int(round(duration_s / self.servo_period)))):
            self.step_servo()

    # ------------------------------------------------------------------ views
    @property
    def time_s(self) -> float:
        """Physics time [s] (0 at the start of the episode, after settling)."""
        return float(self.data.time)

    @property
    def servo_period(self) -> float:
        """Servo period [s]."""
        return self.config.servo_period_s

    def truth(self) -> SimTruth:
        """Ground truth now, from the physical state."""
        return self.tracker.truth(self.time_s, self._pad_to_world())

    @property
    def pad(self) -> TactilePad:
        """Tactile sensing region at the rendered tactile image size."""
        return self.config.pad

    @property
    def p0(self) -> np.ndarray:
        """The fixed point ``p_0`` (3,) [m]: the held end (the left TCP)."""
        return self.tcp_poses()[HOLDING_ARM][:3, 3].copy()

    @property
    def nominal_direction(self) -> np.ndarray:
        """Unit nominal tracing direction (3,)."""
        return self._layout.nominal_direction

    def start_tcp_poses(self) -> dict[str, np.ndarray]:
        """arm -> start ``transform_tcp_to_world`` (4, 4) of this episode."""
        return self._layout.start_tcp_poses()

    def tcp_poses(self) -> dict[str, np.ndarray]:
        """arm -> current ``transform_tcp_to_world`` (4, 4) from the physics."""
        out = {}
        for arm, b in self._tcp_body.items():
            t = np.eye(4)
            t[:3, :3] = self.data.xmat[b].reshape(3, 3)
            t[:3, 3] = self.data.xpos[b]
            out[arm] = t
        return out

    def ee_pose(self) -> np.ndarray:
        """(14,) both TCP poses ``x y z qw qx qy qz`` now (spaces layout)."""
        return self.kinematics.ee_pose(self.robot.joint_positions())

    def rod_points(self) -> np.ndarray:
        """(N, 3) the traced polyline now [m]: rod vertices or the cloth's hem (vertex 0 is the held end)."""
        return np.array(self._object_points())

    # ------------------------------------------------------------------ rendering
    def render_top(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """The top camera's RGB uint8 (height, width, 3) now (default ``config.top_size_px``)."""
        w = int(width if width is not None else self.config.top_size_px[0])
        h = int(height if height is not None else self.config.top_size_px[1])
        return self.renderers.rgb(self.data, "top", h, w)

    def tactile_depth(self) -> np.ndarray:
        """(H, W) depth [m] seen by the pad's camera (finger pads and links hidden: the gel is transparent to it)."""
        pad = self.config.pad
        opt = self._mj.MjvOption()
        opt.geomgroup[1] = 0
        opt.geomgroup[3] = 0
        opt.sitegroup[:] = 0
        return self.renderers.depth(self.data, "tactile", pad.image_height_px, pad.image_width_px, opt).astype(float)

    def close(self) -> None:
        """Free the offscreen renderers now (not whenever the garbage collector gets to them:
        :mod:`~vitac.runtime.sim.mujoco.renderers`); idempotent. Rendering afterwards is a SimError."""
        self.renderers.close()

    def render_tactile(self) -> np.ndarray:
        """The right gripper's GelSight-like RGB uint8 image now (pad image size).

        With ``engine.tactile_texture`` the preset's texture is pressed in, moving with the
        material; with ``engine.tactile_shear`` the markers move with the gel's shear
        (:mod:`~vitac.runtime.sim.mujoco.tactile_surface`).
        """
        depth = self.tactile_depth()
        relief = shear = None
        eng, optics = self.engine, self.optics
        if eng.tactile_texture or eng.tactile_shear:
            cam = self.pad_camera(depth.shape)
        if eng.tactile_texture:
            relief = relief_map(depth, cam, optics.gel_surface_distance_m, self._object_points(), self._rest_arc,
                                self.preset, self._relief_amplitude_m)
        if eng.tactile_shear:
            force = self.pad_tangential_force() @ cam.rotation
            shear = shear_field(force[:2], depth < optics.gel_surface_distance_m, cam.pixel_m,
                                optics.gel_thickness_m, eng.gel_shear_modulus_pa, eng.max_gel_shear_m)
        return render_gelsight(depth, optics, shear_px=shear, frame=self.steps, relief_m=relief)

    def pad_camera(self, shape: tuple[int, ...] | None = None) -> PadCamera:
        """The sensing pad's depth camera now (pose, pixel size; default the pad image size)."""
        pad = self.config.pad
        h, w = (pad.image_height_px, pad.image_width_px) if shape is None else (int(shape[0]), int(shape[1]))
        c = self._tactile_cam
        return PadCamera(self.data.cam_xpos[c].copy(), self.data.cam_xmat[c].reshape(3, 3).copy(),
                         float(self.model.cam_fovy[c]) / h, (h, w))

    def pad_tangential_force(self) -> np.ndarray:
        """(3,) force of the object on the sensing pad, tangential to its face, in the world [N].

        The sum of MuJoCo's contact forces between the object and the camera's pad
        (``mj_contactForce`` gives the force on a contact's second geom, in its frame).
        """
        mj, m, d = self._mj, self.model, self.data
        f6, total = np.zeros(6), np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            g = (int(c.geom[0]), int(c.geom[1]))
            if self._pad_geom not in g:
                continue
            k = 1 if g[0] == self._pad_geom else 0                    # the object's side
            if not (int(c.flex[k]) in self._object_flexes or g[k] in self._object_geoms):
                continue
            mj.mj_contactForce(m, d, i, f6)
            frame = np.asarray(c.frame).reshape(3, 3)                # rows: normal, tangent 1, tangent 2
            f = frame.T @ f6[:3]
            total += f if k == 0 else -f
        normal = d.geom_xmat[self._pad_geom].reshape(3, 3)[:, 0]      # the pad box's face normal (pad x)
        return total - normal * float(total @ normal)

    def tactile_reference(self) -> np.ndarray:
        """A tactile frame of the untouched gel (reference for contact extraction)."""
        pad = self.config.pad
        return reference_image(pad.image_height_px, pad.image_width_px, self.optics)

    def describe(self) -> dict:
        """Episode facts for metadata: object, seed, pad, layout deviations, engine."""
        lay = self._layout.layout
        return {"object": self.preset.name, "object_kind": self.preset.kind, "seed": self.seed,
                "length_m": self.preset.length_m, "p0": lay.p0.tolist(), "direction": lay.direction.tolist(),
                "yaw_rad": lay.yaw_rad, "pitch_rad": lay.pitch_rad, "pad": self.pad.model_dump(),
                "arms": list(ARMS), "sliding_arm": SLIDING_ARM, "holding_arm": HOLDING_ARM, "engine": "mujoco",
                "mujoco": {"version": self._mj.__version__, **self.engine.model_dump()}}
