"""Deformable objects of the MuJoCo engine: 1D presets as elastic rods (a chain of capsules).

MuJoCo 4 removed the ``composite`` cable and its elasticity plugin. Its 1D ``flexcomp``
integrates elasticity explicitly: a cable stiffer than E ~2e6 Pa diverges at the 1 ms step,
and a rod that floppy (EI 2.5e-6 N m^2) is lost by a sliding pinch whatever the expert does
(docs/simulator-mujoco.md). So the rod here is what the composite cable was made of: ``N``
capsule bodies ``rod_0 .. rod_{N-1}`` of length ``ds = L / N``, ``rod_0`` on a free joint and
each next one on a ball joint at the previous one's far end, with bending stiffness
``k = E pi r^4 / (4 ds)`` and the armature and damping of :class:`~.config.RodPhysics`; a
jointless body ``rod_N`` marks the far end. Body ``rod_i`` sits at vertex ``i`` (arc ``i ds``
from ``p_0``). Per preset: length ``L`` and mass ``m = L * mass_per_length`` from
:data:`~vitac.runtime.sim.objects.PRESETS`, radius = half the pinched thickness, finger friction
= the preset's ``friction``, colour = its top-view colour with a ``tip_colour_rgb`` marker at
the free end (visual only, :data:`TIP_RADIUS_M`), and the MuJoCo-only figures
(segments, Young's modulus) from :data:`~vitac.runtime.sim.mujoco.config.ROD_PHYSICS`.

The rod is compiled straight (its rest shape); a seeded layout (:func:`layout_rod`, from
:func:`~vitac.runtime.sim.layout.sample_layout`) gives the vertices at reset, taut from
``p_0`` along the true direction through the right pad, dropping to the table past the
fingers and lying in the crumpled heap beyond, and :func:`chain_qpos` turns them into joint
positions (parallel transport of the segment frames: no twist). Vertex 0 is the end held at
``p_0``: an equality ``connect`` ties it to the left TCP (``hold``), or, while a staged scene
waits for its grasp, vertex 0 and the vertex under the right pad to their places in the
world (``stage_end``, ``stage_grasp``).

2D presets (towel, cloth, napkin) are the flex cloth of :mod:`vitac.runtime.sim.mujoco.cloth`
(another module); :func:`hem_spec` describes its hem to the truth tracker.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from vitac.runtime.errors import SimError
from vitac.runtime.sim.layout import ObjectLayout
from vitac.runtime.sim.mujoco.config import ROD_PHYSICS, RodPhysics
from vitac.runtime.sim.mujoco.scene import FINGER_BITS, OBJECT_BIT, STATIC_BIT
from vitac.runtime.sim.objects import ObjectPreset

__all__ = ["RodSpec", "rod_spec", "rod_xml", "rod_equality_xml", "stage_equality_xml", "hem_spec", "layout_rod",
           "chain_qpos", "rod_geom_name", "ROD_NAME"]

ROD_NAME = "rod"
#: stretch and held-end constraints: stiff, for the same mass-normalisation reason as the
#: pinch (:attr:`~vitac.runtime.sim.mujoco.config.MujocoConfig.pinch_solimp`); MuJoCo's
#: default lets a 0.2 g vertex chain stretch ~20 % under a 2 N pull; at the largest impedance
#: MuJoCo allows (d = 0.9999 from zero violation) and a 2 ms time constant (2 x the 1 ms step)
#: the taut cable stretches < 0.2 % under the pinch.
EQ_SOLREF, EQ_SOLIMP = "0.002 1", "0.9999 0.9999 0.001"


@dataclasses.dataclass(frozen=True)
class RodSpec:
    """One rod as compiled.

    Attributes:
        preset: the object preset.
        physics: its MuJoCo rod figures.
        vertices: ``N + 1`` [-].
        spacing_m: rest length of a segment ``ds = L / N`` [m].
        radius_m: rod radius [m].
        mass_kg: total mass [kg].
    """

    preset: ObjectPreset
    physics: RodPhysics
    vertices: int
    spacing_m: float
    radius_m: float
    mass_kg: float

    def arc_of_vertex(self, i: np.ndarray | int) -> np.ndarray:
        """Arc length from ``p_0`` of vertex ``i`` [m]."""
        return np.asarray(i, dtype=float) * self.spacing_m


#: radius of the free end's visual marker (aglet, cable plug) [m]: the geometric renderer's tip
#: disc (``render_top``), so a policy sees the end on both engines alike. Group 1: hidden from
#: the pad's depth camera and without contacts, so it never imprints the gel or touches anything.
TIP_RADIUS_M = 0.006


def rod_spec(preset: ObjectPreset) -> RodSpec:
    """The rod of a 1D preset.

    Raises:
        SimError: a 2D preset (see the module docstring).
    """
    if preset.kind != "1d":
        raise SimError(f"object {preset.name!r} is a 2D hem, not a rod: the MuJoCo engine models it with "
                       f"vitac.runtime.sim.mujoco.cloth")
    physics = ROD_PHYSICS.get(preset.name, RodPhysics())
    n = physics.segments
    return RodSpec(preset=preset, physics=physics, vertices=n + 1, spacing_m=preset.length_m / n,
                   radius_m=0.5 * preset.thickness_m, mass_kg=preset.length_m * preset.mass_per_length_kg_m)


def rod_geom_name(i: int) -> str:
    """Name of segment ``i``'s capsule."""
    return f"{ROD_NAME}_seg{int(i)}"


def bending_stiffness_nm_rad(spec: RodSpec) -> float:
    """Joint stiffness ``k = E pi r^4 / (4 ds)`` [N m/rad] of the discrete rod."""
    return spec.physics.young_pa * math.pi * spec.radius_m ** 4 / (4.0 * spec.spacing_m)


def _rgba_attr(rgb: tuple[int, int, int]) -> str:
    """MJCF ``rgba`` of an opaque 0-255 RGB colour."""
    return " ".join(f"{c / 255:.4g}" for c in rgb) + " 1"


def rod_xml(spec: RodSpec, solimp: tuple[float, ...] = (0.9999, 0.9999, 0.001, 0.5, 2.0)) -> str:
    """Worldbody MJCF of the straight rod (rest shape), compiled at ``z = 0.5`` along world ``x``.

    ``solimp``: contact impedance (:attr:`MujocoConfig.pinch_solimp`).
    """
    pr, ph = spec.preset, spec.physics
    rgba = _rgba_attr(pr.colour_rgb)
    n, ds, r = spec.vertices - 1, spec.spacing_m, spec.radius_m
    k = bending_stiffness_nm_rad(spec)
    armature = k / ph.bending_mode_rad_s ** 2
    damping = 2.0 * ph.damping_ratio * k / ph.bending_mode_rad_s
    contact = (f'condim="3" solimp="{" ".join(f"{v:.6g}" for v in solimp)}" friction="{pr.friction:.4g} 0.005 0.0001" '
               f'contype="{OBJECT_BIT}" conaffinity="{STATIC_BIT | FINGER_BITS["right"]}"')
    joint = f'<joint type="ball" stiffness="{k:.6g}" damping="{damping:.6g}" armature="{armature:.6g}"/>'
    tip = (f'<geom name="{ROD_NAME}_tip" type="sphere" size="{TIP_RADIUS_M:.6g}" mass="0" '
           f'rgba="{_rgba_attr(pr.tip_colour_rgb)}" '
           'contype="0" conaffinity="0" group="1"/>')
    xml = f'<body name="{ROD_NAME}_{n}" pos="{ds:.9g} 0 0">{tip}</body>'
    for i in range(n - 1, -1, -1):
        head = '<freejoint/>' if i == 0 else joint
        pos = "0 0 0.5" if i == 0 else f"{ds:.9g} 0 0"
        xml = (f'<body name="{ROD_NAME}_{i}" pos="{pos}">{head}'
               f'<geom name="{rod_geom_name(i)}" type="capsule" fromto="0 0 0 {ds:.9g} 0 0" size="{r:.6g}" '
               f'mass="{spec.mass_kg / n:.6g}" rgba="{rgba}" {contact}/>{xml}</body>')
    return xml


def _quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of the smallest rotation taking unit ``a`` to unit ``b``."""
    q = np.r_[1.0 + float(a @ b), np.cross(a, b)]
    if q[0] < 1e-9:  # opposite: a half turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        q = np.r_[0.0, axis]
    return q / np.linalg.norm(q)


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def chain_qpos(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions of the chain through ``points`` (N + 1, 3) [m].

    Returns ``(free, balls)``: the free joint's ``(x, y, z, qw, qx, qy, qz)`` (vertex 0 and
    segment 0's attitude, its ``x`` axis along ``p_1 - p_0``) and (N - 1, 4) ball-joint
    quaternions, each the smallest rotation from the previous segment's direction to the next
    one's in the previous segment's frame (parallel transport: the rod is laid out untwisted).
    The chain's segments have length ``ds``; chords of ``points`` shorter than ``ds`` (corners
    of a resampled polyline) leave later vertices slightly further along than ``points``.
    """
    pts = np.asarray(points, dtype=float)
    dirs = np.diff(pts, axis=0)
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    ex = np.array([1.0, 0.0, 0.0])
    q0 = _quat_between(ex, dirs[0])
    rot = _quat_to_mat(q0)
    balls = np.empty((len(dirs) - 1, 4))
    for i in range(1, len(dirs)):
        q = _quat_between(ex, rot.T @ dirs[i])
        balls[i - 1] = q
        rot = rot @ _quat_to_mat(q)
    return np.r_[pts[0], q0], balls


def stage_equality_xml(end_body: str, grasp_body: str) -> str:
    """The two staging anchors (inactive at compile): the held end and the grasped point in the world."""
    return (f'<connect name="stage_end" body1="{end_body}" body2="world" anchor="0 0 0" active="false"/>'
            f'<connect name="stage_grasp" body1="{grasp_body}" body2="world" anchor="0 0 0" active="false"/>')


def rod_equality_xml(spec: RodSpec, grasp_vertex: int) -> str:
    """The end held by the left TCP (``hold``) and the staging anchors (:func:`stage_equality_xml`).

    ``grasp_vertex``: the vertex under the right pad at the start (``stage_grasp`` holds it).
    """
    return (f'<connect name="hold" body1="{ROD_NAME}_0" body2="yumi_tcp_l" anchor="0 0 0" solref="{EQ_SOLREF}" '
            f'solimp="{EQ_SOLIMP}"/>' + stage_equality_xml(f"{ROD_NAME}_0", f"{ROD_NAME}_{int(grasp_vertex)}"))


def hem_spec(preset: ObjectPreset, n_along: int, hem_thickness_m: float, mass_kg: float) -> RodSpec:
    """The traced hem of a 2D preset as the tracker sees it: a polyline of ``n_along`` vertices."""
    return RodSpec(preset=preset, physics=RodPhysics(segments=max(8, n_along - 1)), vertices=n_along,
                   spacing_m=preset.length_m / (n_along - 1), radius_m=0.5 * hem_thickness_m, mass_kg=mass_kg)


def _resample(points: np.ndarray, spacing: float, count: int) -> np.ndarray:
    """``count`` points every ``spacing`` [m] of arc along a polyline (extended straight past its end)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-9]
    points = points[keep]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    s = np.arange(count) * spacing
    out = np.empty((count, 3))
    for k in range(3):
        out[:, k] = np.interp(s, arc, points[:, k])
    beyond = s > arc[-1]
    if np.any(beyond):
        d = points[-1] - points[-2]
        d /= np.linalg.norm(d)
        out[beyond] = points[-1] + (s[beyond] - arc[-1])[:, None] * d
    return out


def layout_rod(spec: RodSpec, layout: ObjectLayout, grasp_point: np.ndarray, start_arc_m: float) -> np.ndarray:
    """Vertex positions (N + 1, 3) [m] of one seeded layout.

    Taut from ``layout.p0`` to ``grasp_point`` (the right pad centre at ``start_arc_m`` of arc),
    on for 15 mm past the fingers, down to the start of the heap on the table (at the rod's
    radius) and along the heap; resampled every ``spacing_m`` of arc, so the rod starts near
    its rest length.
    """
    r = spec.radius_m
    d = grasp_point - layout.p0
    d /= np.linalg.norm(d)
    past = grasp_point + 0.015 * d
    heap = np.column_stack([layout.heap_xy, np.full(len(layout.heap_xy), r + 1e-4)])
    poly = np.vstack([layout.p0[None], grasp_point[None], past[None], heap])
    pts = _resample(poly, spec.spacing_m, spec.vertices)
    pts[:, 2] = np.maximum(pts[:, 2], r + 1e-4)
    return pts
