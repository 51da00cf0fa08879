"""Deformable objects of the MuJoCo engine: 1D presets as elastic rods (a 1D ``flexcomp``).

MuJoCo 4 removed the ``composite`` cable and its elasticity plugin; a 1D ``flexcomp`` (a
chain of point masses joined by edges, stretch held by edge equality constraints, bending
and stretching elasticity from ``<elasticity>``) is the rod here. Per preset: length ``L``
and mass ``m = L * mass_per_length`` from :data:`~vitac.runtime.sim.objects.PRESETS`, rod
radius = half the pinched thickness, finger friction = the preset's ``friction``, colour =
its top-view colour, and the MuJoCo-only figures (segments, Young's modulus, damping) from :data:`~vitac.runtime.sim.mujoco.config.ROD_PHYSICS`.

The rod is compiled straight (its rest shape) with ``N + 1`` vertices ``ds = L / N`` apart;
a seeded layout (:func:`layout_rod`, from :func:`~vitac.runtime.sim.layout.sample_layout`)
places the vertices at reset: taut from ``p_0`` along the true direction through the right
pad, dropping to the table past the fingers and lying in the crumpled heap beyond, resampled
every ``ds`` of arc length. Vertex 0 is the end held at ``p_0``: an equality ``connect``
ties it to the left TCP (``hold``), or, while a staged scene waits for its grasp, vertex 0
and the vertex under the right pad to their places in the world (``stage_end``,
``stage_grasp``).

2D presets (towel, cloth, napkin) are the flex cloth of :mod:`vitac.runtime.sim.mujoco.cloth`
(another module); :func:`hem_spec` describes its hem to the truth tracker.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from vitac.runtime.errors import SimError
from vitac.runtime.sim.layout import ObjectLayout
from vitac.runtime.sim.mujoco.config import ROD_PHYSICS, RodPhysics
from vitac.runtime.sim.mujoco.scene import FINGER_BITS, OBJECT_BIT, STATIC_BIT
from vitac.runtime.sim.objects import ObjectPreset

__all__ = ["RodSpec", "rod_spec", "rod_xml", "rod_equality_xml", "stage_equality_xml", "hem_spec", "layout_rod",
           "ROD_NAME"]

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


def rod_xml(spec: RodSpec, solimp: tuple[float, ...] = (0.9999, 0.9999, 0.001, 0.5, 2.0)) -> str:
    """Worldbody MJCF of the straight rod (rest shape), compiled at ``z = 0.5`` along world ``x``.

    ``solimp``: contact impedance (:attr:`MujocoConfig.pinch_solimp`).
    """
    pr, ph = spec.preset, spec.physics
    rgba = " ".join(f"{c / 255:.4g}" for c in pr.colour_rgb) + " 1"
    length = spec.spacing_m * (spec.vertices - 1)
    # MuJoCo's elasticity takes the cross-section from `thickness` (the rod's diameter)
    return (f'<flexcomp name="{ROD_NAME}" type="grid" dim="1" count="{spec.vertices} 1 1" '
            f'spacing="{spec.spacing_m:.9g} 1 1" pos="{0.5 * length:.9g} 0 0.5" radius="{spec.radius_m:.6g}" '
            f'mass="{spec.mass_kg:.6g}" rgba="{rgba}">'
            f'<edge equality="true" damping="{ph.edge_damping:.6g}" solref="{EQ_SOLREF}" solimp="{EQ_SOLIMP}"/>'
            f'<elasticity young="{ph.young_pa:.6g}" poisson="{ph.poisson:.6g}" thickness="{2 * spec.radius_m:.6g}" '
            f'damping="{ph.elastic_damping:.6g}"/>'
            f'<contact condim="3" solimp="{" ".join(f"{v:.6g}" for v in solimp)}" friction="{pr.friction:.4g} 0.005 0.0001" '
            f'contype="{OBJECT_BIT}" conaffinity="{STATIC_BIT | FINGER_BITS["right"]}" selfcollide="none"'
            f'/></flexcomp>')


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
