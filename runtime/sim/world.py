"""The tracing world: one object held at ``p_0`` and pinched by the right gripper (paper section III).

:class:`TracingWorld` owns the object's seeded layout and its grasp state and advances them
per servo step from the TCP poses and gripper openings (the mechanics are in
:mod:`vitac.runtime.sim.mechanics`); it renders the top camera and the tactile image and
reports the ground truth (:class:`~vitac.runtime.sim.truth.SimTruth`). It knows nothing
about joints: the simulated robot (:mod:`vitac.runtime.sim.robot`) and the environment
(:mod:`vitac.runtime.sim.env`) turn joint commands into the TCP poses it is stepped with.
Mechanism-level, not a physics engine (see ``docs/simulator.md``).

Frames: world = robot base, table at ``z = 0``. Right pad frame from the TCP with
``transform_pad_to_tcp`` (default: the kinematics' default pad mount). The left TCP is the
fixed point ``p_0`` (the object's end); if the left arm moves, ``p_0`` moves with it.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from vitac.runtime.errors import InputError, describe_array
from vitac.runtime.sim.layout import ObjectLayout, sample_layout, sample_snags
from vitac.runtime.sim.mechanics import Band, PadFrame, band_polygon, imprint_centre, polygon_area
from vitac.runtime.sim.noise import mix_key
from vitac.runtime.sim.objects import ObjectPreset, get_preset
from vitac.runtime.sim.render_tactile import TactileRenderer
from vitac.runtime.sim.render_top import TopRenderer, TopScene
from vitac.runtime.sim.sim_config import SimConfig, SimRobotConfig
from vitac.runtime.sim.truth import COLLISION_KINDS, SimTruth
from vitac.runtime.spaces import ARMS
from vitac.runtime.tactile import TactilePad
from vitac.runtime.transforms import pose_to_matrix

__all__ = ["SimConfig", "SimRobotConfig", "TracingWorld", "DEFAULT_PAD_MOUNT"]

#: The kinematics' default pad mount ``transform_pad_to_tcp`` (pose 7-vector), duplicated here
#: so the world does not need Pinocchio; ``vitac.runtime.kinematics`` is the reference.
DEFAULT_PAD_MOUNT: tuple[float, ...] = (0.0, 0.0, 0.0, 0.5, -0.5, 0.5, -0.5)

_CAMERA_TOP, _CAMERA_TACTILE = 1, 2


class TracingWorld:
    """One tracing scene: the object, its grasp by the right gripper, both renderers.

    Args:
        preset: object preset or its name (:data:`~vitac.runtime.sim.objects.PRESETS`).
        config: simulator configuration.
        seed: episode seed (layout, heap, noise).
        transform_pad_to_tcp: (4, 4) pose of the right pad in the right TCP frame; default
            :data:`DEFAULT_PAD_MOUNT`.

    Raises:
        SimError: unknown preset name.
    """

    def __init__(self, preset: ObjectPreset | str, config: SimConfig | None = None, seed: int = 0,
                 transform_pad_to_tcp: np.ndarray | None = None):
        self.preset = get_preset(preset) if isinstance(preset, str) else preset
        self.config = config if config is not None else SimConfig()
        mount = pose_to_matrix(np.array(DEFAULT_PAD_MOUNT)) if transform_pad_to_tcp is None \
            else np.asarray(transform_pad_to_tcp, dtype=float)
        if mount.shape != (4, 4) or not np.all(np.isfinite(mount)):
            raise InputError("transform_pad_to_tcp", "finite (4, 4) transform", describe_array(mount))
        self.transform_pad_to_tcp = mount
        self.pad: TactilePad = self.config.pad
        self._tactile = TactileRenderer(
            self.preset, self.pad, markers=self.config.tactile_markers,
            marker_spacing_m=self.config.marker_spacing_m, marker_radius_m=self.config.marker_radius_m,
            noise_std=self.config.tactile_noise_std, noise_bank_size=self.config.noise_bank_size,
            seed=_CAMERA_TACTILE)
        self._top_renderers: dict[tuple[int, int], TopRenderer] = {}
        self.reset(seed)

    # ------------------------------------------------------------------ set-up
    def reset(self, seed: int) -> None:
        """Start a new episode: new seeded layout, grasp at the start arc length, t = 0."""
        self.seed = int(seed)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xD1]))
        self.layout: ObjectLayout = sample_layout(self.preset, self.config, rng)
        self.snag_arcs_m, self.snag_shifts_m = sample_snags(
            self.preset, self.config, np.random.default_rng(np.random.SeedSequence([self.seed, 0x5A])))
        self._next_snag = 0
        self._snag = 0.0
        self.time_s = 0.0
        self.steps = 0
        self._s_centre = float(self.config.start_arc_length_m)
        self._drift = 0.0
        self._holding, self._dropped, self._over_traced = True, False, False
        self._staged = False
        self._collision: str | None = None
        self._event = ""
        self._taut = True
        self._p0 = self.layout.p0.copy()
        self._tcp = self.start_tcp_poses()
        self._openings = np.array([self.preset.thickness_m, self.preset.thickness_m])
        self._band: Band | None = None
        self._truth: SimTruth | None = None
        self._update_band()

    def start_tcp_poses(self) -> dict[str, np.ndarray]:
        """arm -> start ``transform_tcp_to_world`` (4, 4): left at ``p_0``, right pinching at ``s_0``.

        Both grippers point straight down (TCP orientation: the right pad's ``u`` along the
        nominal direction, ``v`` down); the right pad centre sits on the object's true line
        at the start arc length, shifted by the seeded start offset.
        """
        lay = self.layout
        rot = self.nominal_tcp_rotation()
        left = np.eye(4)
        left[:3, :3] = rot
        left[:3, 3] = lay.p0
        pad_rot = rot @ self.transform_pad_to_tcp[:3, :3]
        e_v = pad_rot[:, 1]
        pad_origin = lay.p0 + self.config.start_arc_length_m * lay.direction - lay.start_offset_m * e_v
        right = np.eye(4)
        right[:3, :3] = rot
        right[:3, 3] = pad_origin - rot @ self.transform_pad_to_tcp[:3, 3]
        return {"left": left, "right": right}

    def nominal_tcp_rotation(self) -> np.ndarray:
        """(3, 3) TCP orientation whose pad ``u`` is the nominal direction and ``v`` points down."""
        m = self.transform_pad_to_tcp[:3, :3]
        d = self.layout.nominal_direction.copy()
        d[2] = 0.0
        d /= np.linalg.norm(d)
        down = np.array([0.0, 0.0, -1.0])
        pad_rot = np.column_stack([d, down, np.cross(d, down)])  # pad axes in the world
        return pad_rot @ m.T

    @property
    def nominal_direction(self) -> np.ndarray:
        """Unit nominal tracing direction (3,) in the world (the true one deviates)."""
        return self.layout.nominal_direction.copy()

    @property
    def p0(self) -> np.ndarray:
        """The fixed point ``p_0`` (3,) [m]."""
        return self._p0.copy()

    # ------------------------------------------------------------------ stepping
    def stage(self, transform_tcp_to_world: dict[str, np.ndarray], gripper_openings: np.ndarray) -> None:
        """The object lies ready, not yet grasped (a pre-trace starts from here).

        The grippers are placed (no contact, no band); the grasp happens in :meth:`step` when
        both grippers have closed on the object (openings within its thickness plus
        ``grip_clearance_m``) with both TCPs within ``grasp_tolerance_m`` of their start poses.
        """
        self._staged, self._holding = True, False
        self._tcp = {arm: np.asarray(transform_tcp_to_world[arm], dtype=float).copy() for arm in ARMS}
        self._openings = np.asarray(gripper_openings, dtype=float).copy()
        self._band, self._truth = None, None
        self._event = "waiting for the grasp"

    @property
    def staged(self) -> bool:
        """The object lies ready and has not been grasped yet."""
        return self._staged

    def _try_grasp(self) -> None:
        cfg, pr = self.config, self.preset
        closed = bool(np.all(self._openings <= pr.thickness_m + cfg.grip_clearance_m))
        starts = self.start_tcp_poses()
        near = all(float(np.linalg.norm(self._tcp[arm][:3, 3] - starts[arm][:3, 3])) <= cfg.grasp_tolerance_m
                   for arm in ARMS)
        if closed and near:
            self._staged, self._holding, self._event = False, True, ""
            self.sync(self._tcp, self._openings)

    def step(self, dt: float, transform_tcp_to_world: dict[str, np.ndarray], gripper_openings: np.ndarray) -> None:
        """Advance the mechanics by ``dt`` [s] to the given TCP poses and gripper openings [m].

        Raises:
            InputError: a non-positive ``dt``, a missing arm, a non-finite pose or openings.
        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise InputError("dt", "a finite time step > 0 [s]", repr(dt))
        tcp = {}
        for arm in ARMS:
            if arm not in transform_tcp_to_world:
                raise InputError("transform_tcp_to_world", f"a pose for each arm {ARMS}",
                                 f"keys {sorted(transform_tcp_to_world)}")
            t = np.array(transform_tcp_to_world[arm], dtype=float)  # a copy: callers may reuse theirs
            if t.shape != (4, 4) or not np.all(np.isfinite(t)):
                raise InputError(f"transform_tcp_to_world[{arm!r}]", "finite (4, 4)", describe_array(t))
            tcp[arm] = t
        g = np.asarray(gripper_openings, dtype=float)
        if g.shape != (2,) or not np.all(np.isfinite(g)):
            raise InputError("gripper_openings", "finite (2,) openings (left, right) [m]", describe_array(g))
        self.time_s += float(dt)
        self.steps += 1
        self._tcp, self._openings = tcp, g.copy()
        self._truth = None
        self._check_collisions()
        if self._staged and self._collision is None:
            self._try_grasp()
            return
        if self._collision is not None or not self._holding:
            return
        self._p0 = tcp["left"][:3, 3].copy()
        cfg, pr = self.config, self.preset
        limit = pr.thickness_m + cfg.grip_clearance_m
        if g[0] > limit:
            self._lose("dropped", f"left gripper opened to {g[0] * 1e3:.1f} mm (> {limit * 1e3:.1f} mm): end released")
            return
        if g[1] > limit:
            self._lose("dropped", f"right gripper opened to {g[1] * 1e3:.1f} mm (> {limit * 1e3:.1f} mm)")
            return
        pad = self._pad_frame()
        sigma_c = float((pad.origin - self._p0) @ self.layout.direction)
        slid = max(0.0, sigma_c - self._s_centre)
        self._s_centre += slid
        self._taut = sigma_c >= self._s_centre - cfg.slack_tolerance_m
        if pr.kind == "2d":
            ratio = pr.mass_per_length_kg_m / pr.friction
            self._drift += cfg.drift_gain_m2_kg * ratio * slid + cfg.drift_creep_m_s_per_kg_m * ratio * dt
        arcs = self.snag_arcs_m
        while self._next_snag < len(arcs) and arcs[self._next_snag] <= self._s_centre:
            self._snag += float(self.snag_shifts_m[self._next_snag])
            self._next_snag += 1
        self._update_band(pad)

    def sync(self, transform_tcp_to_world: dict[str, np.ndarray], gripper_openings: np.ndarray) -> None:
        """Place the grippers without advancing time (after IK at reset): the grasp is re-read.

        The right pad's position along the object becomes the start arc length (the object
        is taken where the gripper pinches it); offset and angle follow from the pose.
        """
        self._tcp = {arm: np.asarray(transform_tcp_to_world[arm], dtype=float).copy() for arm in ARMS}
        self._openings = np.asarray(gripper_openings, dtype=float).copy()
        self._p0 = self._tcp["left"][:3, 3].copy()
        pad = self._pad_frame()
        self._s_centre = float((pad.origin - self._p0) @ self.layout.direction)
        self._truth = None
        self._update_band(pad)

    @property
    def drift_m(self) -> float:
        """Accumulated 2D hem drift toward the finger opening [m]."""
        return self._drift

    @property
    def holding(self) -> bool:
        """The right gripper still holds the object."""
        return self._holding

    def report_collision(self, kind: str, message: str = "") -> None:
        """Record a collision detected outside the world (``"joint_limit"`` from the robot)."""
        if kind not in COLLISION_KINDS:
            raise InputError("kind", f"one of {COLLISION_KINDS}", repr(kind))
        if self._collision is None:
            self._collision = kind
            self._event = message or kind
            self._truth = None

    def _lose(self, how: str, message: str) -> None:
        self._holding = False
        self._dropped = how == "dropped"
        self._over_traced = how == "over_traced"
        self._event = message
        self._truth = None

    def _pad_frame(self) -> PadFrame:
        return PadFrame.from_transform(self._tcp["right"] @ self.transform_pad_to_tcp)

    def _check_collisions(self) -> None:
        if self._collision is not None:
            return
        cfg = self.config
        left, right = self._tcp["left"], self._tcp["right"]
        dist = float(np.linalg.norm(left[:3, 3] - right[:3, 3]))
        if dist < cfg.gripper_distance_min_m:
            self.report_collision("gripper_gripper", f"grippers {dist * 1e3:.1f} mm apart "
                                  f"(< {cfg.gripper_distance_min_m * 1e3:.1f} mm)")
            return
        for arm, t in (("left", left), ("right", right)):
            # the TCP z axis points from the fingertips back to the wrist (kinematics module)
            tip = t[:3, 3] - cfg.fingertip_length_m * t[:3, 2]
            if tip[2] < cfg.table_margin_m:
                self.report_collision(f"table_{arm}", f"{arm} fingertips at z = {tip[2] * 1e3:.1f} mm "
                                      f"(< {cfg.table_margin_m * 1e3:.1f} mm)")
                return

    def _update_band(self, pad: PadFrame | None = None) -> None:
        """Band of the object in the right pad, and the drop / over-tracing checks."""
        pad = pad if pad is not None else self._pad_frame()
        lay, pr, cfg = self.layout, self.preset, self.config
        d_pad = np.array([lay.direction @ pad.e_u, lay.direction @ pad.e_v])
        norm = float(np.linalg.norm(d_pad))
        if norm < 0.2:
            self._band = None
            self._lose("dropped", "object no longer runs through the fingers (gripper turned across it)")
            return
        f = d_pad / norm
        sigma_c = float((pad.origin - self._p0) @ lay.direction)
        point = pad.to_pad(self._p0 + sigma_c * lay.direction)
        band = Band(point=point, direction=f, width_m=pr.width_m, arc_at_point=self._s_centre, length_m=pr.length_m)
        if self._drift or self._snag:
            band = dataclasses.replace(band, point=point + (self._drift + self._snag) * band.normal)
        self._band = band
        half_w, half_h = 0.5 * self.pad.width_m, 0.5 * self.pad.height_m
        # the centre line's extent inside the sensing region (along f, from band.point)
        lam = _line_extent(band.point, f, half_w, half_h)
        if lam is not None and band.end_lambda_m < lam[0] + cfg.min_hold_length_m:
            self._lose("over_traced", f"free end passed through the fingers at s_c = {self._s_centre:.3f} m "
                       f"(L = {pr.length_m:.3f} m)")
            return
        if abs(band.offset_m) > half_h + cfg.drop_margin_m or lam is None:
            self._lose("dropped", f"object slipped out of the sensing region (offset {band.offset_m * 1e3:.1f} mm, "
                       f"half-height {half_h * 1e3:.1f} mm)")

    # ------------------------------------------------------------------ truth
    def truth(self) -> SimTruth:
        """Ground truth now (cached until the next step)."""
        if self._truth is None:
            self._truth = self._compute_truth()
        return self._truth

    def _compute_truth(self) -> SimTruth:
        pr, pad = self.preset, self.pad
        nan2, nan3 = np.full(2, np.nan), np.full(3, np.nan)
        uv, ab, world = nan2, nan2, nan3
        present = False
        band = self._band
        arc = min(self._s_centre, pr.length_m)
        offset = angle = math.nan
        if band is not None:
            offset, angle = band.offset_m, band.angle_rad
        if self._holding and band is not None:
            poly = band_polygon(band, 0.5 * pad.width_m, 0.5 * pad.height_m)
            if polygon_area(poly) >= self.config.min_contact_area_m2:
                present = True
                ab = imprint_centre(poly)
                uv = ab * pad.p2m + pad.centre_px
                world = self._pad_frame().to_world(ab)
                arc = float(np.clip(band.arc_at(ab), 0.0, pr.length_m))
        return SimTruth(time_s=self.time_s, object=pr.name, kind=pr.kind, arc_length_m=arc, length_m=pr.length_m,
                        completion_true=arc / pr.length_m, contact_present=present, offset_m=offset,
                        angle_rad=angle, contact_uv_px=uv, contact_pad_m=ab, contact_world=world,
                        p0=self._p0.copy(), holding=self._holding, dropped=self._dropped,
                        over_traced=self._over_traced, collision=self._collision, taut=self._taut,
                        drift_m=self._drift, remaining_m=max(0.0, pr.length_m - self._s_centre), event=self._event,
                        snag_m=self._snag)

    # ------------------------------------------------------------------ rendering
    def render_tactile(self) -> np.ndarray:
        """The right gripper's tactile image now, RGB uint8 (pad image size)."""
        band = self._band if self._holding else None
        return self._tactile.render(band, mix_key(self.seed, self.steps, _CAMERA_TACTILE))

    def tactile_reference(self) -> np.ndarray:
        """A tactile frame of the untouched gel (a reference frame for contact extraction)."""
        return self._tactile.reference()

    def render_top(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """The top camera's image now, RGB uint8 (height, width, 3); default ``config.top_size_px``."""
        w = int(width if width is not None else self.config.top_size_px[0])
        h = int(height if height is not None else self.config.top_size_px[1])
        if not (16 <= w <= 4096 and 16 <= h <= 4096):
            raise InputError("top image size", "16..4096 px per side", f"{w}x{h}")
        key = (w, h)
        if key not in self._top_renderers:
            if len(self._top_renderers) > 4:
                self._top_renderers.clear()
            self._top_renderers[key] = TopRenderer(self.config, w, h, seed=_CAMERA_TOP)
        return self._top_renderers[key].render(self.top_scene(), mix_key(self.seed, self.steps, _CAMERA_TOP))

    def top_scene(self) -> TopScene:
        """What the top camera sees now (object polylines and gripper poses)."""
        pr, lay = self.preset, self.layout
        truth = self.truth()
        contact = truth.contact_world if truth.contact_present else self._tcp["right"][:3, 3]
        s = min(self._s_centre, pr.length_m)
        if self._holding:
            taut = np.array([self._p0, contact])
            height = max(0.0, float(contact[2]))
            pickup = s + height
            if pickup < pr.length_m:
                i0 = int(np.searchsorted(lay.heap_arc, pickup))
                heap = np.vstack([lay.heap_point(pickup)[None], lay.heap_xy[i0:]])
                hanging = np.array([contact, np.r_[heap[0], 0.0]])
                free_end = np.r_[heap[-1], 0.0]
            else:  # the tail dangles below the fingers
                heap = np.zeros((0, 2))
                free_end = contact - np.array([0.0, 0.0, max(0.0, pr.length_m - s)])
                hanging = np.array([contact, free_end])
        else:
            # lost: the traced part fell onto the pad where it was, the rest stays in the heap
            taut = np.array([self._p0 * [1, 1, 0], contact * [1, 1, 0]])
            i0 = int(np.searchsorted(lay.heap_arc, s))
            heap = lay.heap_xy[i0:] if i0 < len(lay.heap_xy) else lay.heap_xy[-1:]
            hanging = np.array([contact * [1, 1, 0], np.r_[heap[0], 0.0]])
            free_end = np.r_[heap[-1], 0.0]
        return TopScene(preset=pr, taut_xyz=taut, hanging_xyz=hanging, heap_xy=heap, free_end_xyz=free_end,
                        tcp={arm: t.copy() for arm, t in self._tcp.items()}, gripper_openings=self._openings.copy())


def _line_extent(point: np.ndarray, f: np.ndarray, half_w: float, half_h: float) -> tuple[float, float] | None:
    """Parameter range ``[lam_a, lam_b]`` of the line ``point + lam f`` inside the rectangle, or None."""
    lo, hi = -math.inf, math.inf
    for k, half in ((0, half_w), (1, half_h)):
        if abs(f[k]) < 1e-12:
            if abs(point[k]) > half:
                return None
            continue
        a, b = (-half - point[k]) / f[k], (half - point[k]) / f[k]
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    return (lo, hi) if lo < hi else None

