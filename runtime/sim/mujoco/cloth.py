"""2D objects (towel, cloth, napkin) as MuJoCo flex cloth with a hem to trace (issue 17).

The cloth is a rectangle of ``n_along x n_across`` point-mass vertices (bodies
``<name>_<k>``, ``k = i * n_across + j``, ``i`` along the hem from the held corner, ``j``
across it), each on three world-axis slide joints, as MuJoCo's ``flexcomp`` makes them.
Three flexes share these bodies:

- ``<name>``: the fabric, all triangles of the grid (contact radius ``fabric_thickness_m / 2``,
  at least 0.75 mm: thinner sheets let falling vertices sink into the table).
- ``<name>_hem``: the hem, a 1D flex of capsules along column 0 (the traced edge, the one
  the sliding gripper pinches; paper, section V-A: the towel's hem is traced), thicker than
  the fabric: contact radius ``hem_thickness_m / 2`` (the 2-4 mm the tactile pad feels).
  The hem's extra cloth (``hem_density_ratio`` layers over ``hem_width_m``) is lumped on
  its vertices.
- ``<name>_band``: the first strip of triangles (columns 0-1) again, without contact, adding
  the bending elasticity ``hem_young_pa - young_pa``: the hem band is stiffer.

A real hem (6 mm) is narrower than the grid spacing; triangles that thin make the explicit
(Euler) integration unstable at 2 ms, so the band is one grid column wide.

Stretching is held by flex edge equality constraints (edge length = rest length; stable
under any integrator), bending by the flex's Kirchhoff plate elasticity (``elastic2d="bend"``,
rigidity ``D = E t^3 / (12 (1 - nu^2))`` [N m]) with Rayleigh damping; no self-collision.
The flexes have contact priority 1, so the cloth's ``friction`` governs its finger
contacts whatever the pads' friction. The held corner (vertex 0, ``p_0``, the fixed point
of the completion label, DESIGN.md) is connected to the left gripper body by a ``connect``
equality, or pinned in the world when no body is given.

The rest shape is flat (elasticity measures bending from it); the seeded heap of the
untraced part is set afterwards as joint positions (:func:`heap_vertices`,
:func:`place_cloth`) and left to fall and settle (:func:`settle`). Reading the cloth back
from a running simulation (hem points, arc lengths, the free end) is
:mod:`~vitac.runtime.sim.mujoco.cloth_state`.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import InputError, SimError, describe_array
from vitac.runtime.sim.layout import ObjectLayout
from vitac.runtime.sim.objects import ObjectPreset, TextureName, get_preset

__all__ = ["ClothSpec", "CLOTH_MATERIALS", "cloth_sections", "cloth_mjcf", "add_cloth_to_mjcf", "rest_vertices",
           "heap_vertices", "place_cloth", "settle"]

#: Per-preset fabric elasticity: (Young's modulus [Pa], Poisson ratio [-], Rayleigh damping [s]).
#: The unseen napkin (starched cotton) is stiffer in bending per thickness than both seen cloths.
CLOTH_MATERIALS: dict[str, tuple[float, float, float]] = {
    "towel": (2.0e5, 0.3, 0.002),
    "cloth": (4.0e5, 0.3, 0.002),
    "napkin": (1.5e6, 0.3, 0.002),
}
_DEFAULT_MATERIAL = (4.0e5, 0.3, 0.002)
#: Hem band's Young's modulus over the fabric's [-] (towel band EI = D w = 2.6e-5 N m^2); 10x traced
#: no better and left the heap moving at 3.5 cm/s after 0.6 s (docs/simulator-mujoco-cloth.md).
HEM_STIFFNESS_RATIO = 3.0


def _rgba(rgb: tuple[int, int, int]) -> tuple[float, float, float, float]:
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0, 1.0)


class ClothSpec(ConfigModel):
    """The MuJoCo model of one 2D preset.

    Attributes:
        name: prefix of the bodies and flexes (``<name>_<k>``, ``<name>``, ``<name>_hem``).
        object_name: the preset it models.
        length_m: hem length ``L`` from the held corner ``p_0`` to the free end [m].
        fabric_width_m: extent of the fabric across the hem [m].
        hem_width_m: width of the real hem (its extra mass; the tip marker's size) [m].
        hem_thickness_m: hem thickness the pads pinch [m] (its contact radius is half).
        fabric_thickness_m: fabric shell thickness (elasticity and contact) [m].
        n_along: vertices along the hem [-]; n_across: vertices across (column 0 the hem) [-].
        mass_kg: total mass [kg] (the preset's mass per metre of hem times ``L``).
        hem_density_ratio: areal density of the hem over the fabric's (folded layers) [-].
        young_pa / hem_young_pa: Young's modulus of the fabric / hem [Pa].
        poisson: Poisson ratio [-].
        damping_s: Rayleigh damping of the elasticity [s].
        friction: cloth Coulomb friction (sliding) [-].
        edge_solref / edge_solimp: ``(time constant [s], damping ratio [-])`` and impedance
            of the edge constraints and the held corner's ``connect``; with light vertices an
            impedance below 1 lets a few newtons open them by centimetres, hence ~0.9999.
        contact_solref / contact_solimp: the cloth's contact softness (priority 1: used for
            every contact with it). Light vertices make default contacts soft (a 3 N pinch
            would sink centimetres); ``(2 timestep, 1)`` and an impedance near 1 keep the
            penetration of a pinch below a millimetre.
        contype / conaffinity: collision bits (defaults: the scene's object bit 8; table 1
            and right pads 16).
        rgba / hem_rgba / tip_rgba: colours of the fabric, hem and free-end marker [0-1].
        texture: the preset's tactile texture name.
        taut_length_m: hem length held straight from ``p_0`` toward the sliding gripper in
            the initial layout [m] (the simulator's ``start_arc_length_m``).
        fall_angle_rad: below the taut part the untraced hem descends toward the table at this
            angle below the horizontal tracing direction [rad] (pi/2: straight down).
        base_clearance_m: the laid-out fabric keeps this horizontal distance from the robot
            base's vertical axis (the world origin; the YuMi torso is a 0.09 m capsule there)
            when the other side of the hem allows it [m].
        table_z_m: table height [m].
    """

    name: str = Field("cloth", pattern=r"^[A-Za-z][A-Za-z0-9]*$")
    object_name: str
    length_m: float = Field(gt=0.05, le=1.0)
    fabric_width_m: float = Field(gt=0.02, le=1.0)
    hem_width_m: float = Field(gt=0.001, le=0.03)
    hem_thickness_m: float = Field(gt=0.0005, le=0.01)
    fabric_thickness_m: float = Field(gt=0.0002, le=0.01)
    n_along: int = Field(12, ge=3, le=80)
    n_across: int = Field(6, ge=3, le=40)
    mass_kg: float = Field(gt=0.0, le=2.0)
    hem_density_ratio: float = Field(3.0, ge=1.0, le=10.0)
    young_pa: float = Field(gt=0.0, le=1e9)
    hem_young_pa: float = Field(gt=0.0, le=1e9)
    poisson: float = Field(0.3, ge=0.0, lt=0.5)
    damping_s: float = Field(0.002, ge=0.0, le=0.1)
    friction: float = Field(gt=0.0, le=3.0)
    edge_solref: tuple[float, float] = (0.004, 1.0)
    edge_solimp: tuple[float, float, float] = (0.9999, 0.9999, 0.001)
    contact_solref: tuple[float, float] = (0.004, 1.0)
    contact_solimp: tuple[float, float, float] = (0.9999, 0.9999, 0.001)
    contype: int = Field(8, ge=0)
    conaffinity: int = Field(17, ge=0)
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    hem_rgba: tuple[float, float, float, float] = (0.4, 0.4, 0.4, 1.0)
    tip_rgba: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 1.0)
    texture: TextureName = "plain_weave"
    taut_length_m: float = Field(0.06, ge=0.0, le=0.3)
    fall_angle_rad: float = Field(math.pi / 2, gt=0.0, le=math.pi / 2)
    base_clearance_m: float = Field(0.10, ge=0.0, le=1.0)
    table_z_m: float = 0.0

    @classmethod
    def from_preset(cls, preset: ObjectPreset | str, **overrides: Any) -> "ClothSpec":
        """The cloth of a 2D preset; ``overrides`` replace any field (``n_along=20``).

        Defaults: ``n_along = ceil(L / 0.04) + 1`` (4 cm hem segments), 6 columns; hem
        thickness = the preset's pinched thickness clipped to 2-4 mm; fabric thickness half
        the hem's (a hem is the fabric folded over); the hem band ``HEM_STIFFNESS_RATIO`` (3x)
        stiffer than the fabric.

        Raises:
            SimError: the preset is unknown or 1D.
        """
        p = get_preset(preset) if isinstance(preset, str) else preset
        if p.kind != "2d":
            raise SimError(f"object {p.name!r} is {p.kind}; a MuJoCo cloth needs a 2d preset (towel, cloth, napkin)")
        young, poisson, damping = CLOTH_MATERIALS.get(p.name, _DEFAULT_MATERIAL)
        hem_t = float(np.clip(p.thickness_m, 0.002, 0.004))
        dark = tuple(int(0.8 * c) for c in p.colour_rgb)
        fields: dict[str, Any] = dict(
            object_name=p.name, length_m=p.length_m, fabric_width_m=p.fabric_width_m, hem_width_m=p.width_m,
            hem_thickness_m=hem_t, fabric_thickness_m=hem_t / 2.0, n_along=int(math.ceil(p.length_m / 0.04)) + 1,
            mass_kg=p.mass_per_length_kg_m * p.length_m, young_pa=young, hem_young_pa=HEM_STIFFNESS_RATIO * young,
            poisson=poisson, damping_s=damping, friction=p.friction, rgba=_rgba(p.colour_rgb), hem_rgba=_rgba(dark),
            tip_rgba=_rgba(p.tip_colour_rgb), texture=p.texture)
        fields.update(overrides)
        return cls(**fields)

    @property
    def n_vertices(self) -> int:
        """Number of vertices (bodies) [-]."""
        return self.n_along * self.n_across

    def along_m(self) -> np.ndarray:
        """Material coordinate ``s`` of each row along the hem (n_along,) [m]."""
        return np.linspace(0.0, self.length_m, self.n_along)

    def across_m(self) -> np.ndarray:
        """Material coordinate ``w`` of each column across the hem (n_across,) [m]."""
        return np.linspace(0.0, self.fabric_width_m, self.n_across)


def _frame(layout: ObjectLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``p_0``, the hem direction ``d`` and the horizontal across direction ``lat = z x d``."""
    p0 = np.asarray(layout.p0, dtype=float)
    d = np.asarray(layout.direction, dtype=float)
    lat = np.cross([0.0, 0.0, 1.0], d)
    n = np.linalg.norm(lat)
    lat = lat / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    return p0, d / np.linalg.norm(d), lat


def rest_vertices(spec: ClothSpec, layout: ObjectLayout) -> np.ndarray:
    """The flat rest shape (n_vertices, 3) [m]: ``p_0 + s d + w lat`` (vertex ``i n_across + j``)."""
    p0, d, lat = _frame(layout)
    s, w = np.meshgrid(spec.along_m(), spec.across_m(), indexing="ij")
    return (p0 + s[..., None] * d + w[..., None] * lat).reshape(-1, 3)


def _triangles(rows: int, cols: list[int], n_across: int) -> list[tuple[int, int, int]]:
    """Counter-clockwise triangles (global vertex ids) of the grid strip spanning ``cols``."""
    tris = []
    for i in range(rows - 1):
        for j0, j1 in zip(cols[:-1], cols[1:]):
            a, b, c, e = i * n_across + j0, i * n_across + j1, (i + 1) * n_across + j0, (i + 1) * n_across + j1
            tris += [(a, c, b), (b, c, e)]
    return tris


def _vertex_masses(spec: ClothSpec, rest: np.ndarray) -> np.ndarray:
    """Lumped vertex masses (n_vertices,) [kg], scaled to ``mass_kg``: a third of each
    triangle's area (areal density 1), plus the hem's extra layers,
    ``(hem_density_ratio - 1) hem_width_m`` per metre, on the hem vertices."""
    m = np.zeros(spec.n_vertices)
    for t in _triangles(spec.n_along, list(range(spec.n_across)), spec.n_across):
        m[list(t)] += 0.5 * np.linalg.norm(np.cross(rest[t[1]] - rest[t[0]], rest[t[2]] - rest[t[0]])) / 3.0
    hem = np.arange(spec.n_along) * spec.n_across
    extra = (spec.hem_density_ratio - 1.0) * spec.hem_width_m * spec.length_m
    share = np.ones(spec.n_along)
    share[[0, -1]] = 0.5  # each hem vertex carries half of its neighbouring segments
    m[hem] += extra * share / share.sum()
    return m * (spec.mass_kg / m.sum())


def _f(v: Any) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def cloth_sections(spec: ClothSpec, layout: ObjectLayout, held_body: str | None = None) -> str:
    """The cloth's top-level MJCF sections (``<worldbody>``, ``<deformable>``, ``<equality>``).

    MJCF merges repeated sections, so the text may be pasted at the top level of any model
    (:func:`add_cloth_to_mjcf`). The model needs ``integrator`` Euler (the engine's, 2 ms
    step) or discrete.

    Args:
        spec: the cloth.
        layout: its seeded layout: the held corner sits at ``layout.p0``, the hem runs along
            ``layout.direction``.
        held_body: the body holding the corner (the left gripper's TCP body); the vertex is
            connected to it where both are at compile time. ``None``: pinned at ``p_0``.
    """
    rest = rest_vertices(spec, layout)
    mass = _vertex_masses(spec, rest)
    n, na = spec.n_along, spec.n_across
    bodies = []
    for k, (p, m) in enumerate(zip(rest, mass)):
        name = f"{spec.name}_{k}"
        tip = (f'<geom name="{spec.name}_tip" type="sphere" size="{max(spec.hem_width_m, 0.004):.6g}" '
               f'rgba="{_f(spec.tip_rgba)}" contype="0" conaffinity="0" group="1"/>') if k == (n - 1) * na else ""
        if k == 0 and held_body is None:
            bodies.append(f'<body name="{name}" pos="{_f(p)}"/>')
            continue
        inertia = max(m * spec.hem_thickness_m ** 2 / 6.0, 1e-12)
        bodies.append(f'<body name="{name}" pos="{_f(p)}"><inertial pos="0 0 0" mass="{m:.6g}" '
                      f'diaginertia="{inertia:.3g} {inertia:.3g} {inertia:.3g}"/>'
                      '<joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>'
                      f'<joint type="slide" axis="0 0 1"/>{tip}</body>')

    def flex(name: str, ids: list[int], dim: int, elems: list[int], radius: float, rgba: tuple,
             contact: bool, young: float, thickness: float) -> str:
        local = {g: li for li, g in enumerate(ids)}
        bits = f'contype="{spec.contype}" conaffinity="{spec.conaffinity}"' if contact else 'contype="0" conaffinity="0"'
        elastic = (f'<elasticity young="{young:.6g}" poisson="{spec.poisson:.6g}" thickness="{thickness:.6g}" '
                   f'damping="{spec.damping_s:.6g}" elastic2d="bend"/>') if dim == 2 else ""
        return (f'<flex name="{name}" dim="{dim}" radius="{radius:.6g}" rgba="{_f(rgba)}" '
                f'body="{" ".join(f"{spec.name}_{g}" for g in ids)}" element="{" ".join(str(local[v]) for v in elems)}">'
                f'<contact condim="3" friction="{spec.friction:.6g} 0.005 0.0001" priority="1" selfcollide="none" '
                f'solref="{_f(spec.contact_solref)}" solimp="{_f(spec.contact_solimp)}" {bits}/>{elastic}</flex>')

    every = list(range(spec.n_vertices))
    tris = [v for t in _triangles(n, list(range(na)), na) for v in t]
    edge = [i * na for i in range(n)]
    band_ids = [i * na + j for i in range(n) for j in (0, 1)]
    band = [v for t in _triangles(n, [0, 1], na) for v in t]
    fabric = flex(spec.name, every, 2, tris, max(spec.fabric_thickness_m / 2, 0.00075), spec.rgba, True,
                  spec.young_pa, spec.fabric_thickness_m)
    hem = flex(f"{spec.name}_hem", edge, 1, [v for i in range(n - 1) for v in (edge[i], edge[i + 1])],
               spec.hem_thickness_m / 2, spec.hem_rgba, True, 0.0, 0.0)
    stiff = ""
    if spec.hem_young_pa > spec.young_pa:
        stiff = flex(f"{spec.name}_band", band_ids, 2, band, max(spec.fabric_thickness_m / 2, 0.0005), spec.hem_rgba,
                     False, spec.hem_young_pa - spec.young_pa, spec.fabric_thickness_m)
    solref = f'solref="{_f(spec.edge_solref)}" solimp="{_f(spec.edge_solimp)}"'
    eq = f'<flex flex="{spec.name}" {solref}/><flex flex="{spec.name}_hem" {solref}/>'
    if held_body is not None:
        eq += f'<connect name="{spec.name}_held" body1="{spec.name}_0" body2="{held_body}" anchor="0 0 0" {solref}/>'
    return (f'<worldbody>{"".join(bodies)}</worldbody>\n<deformable>{fabric}{hem}{stiff}</deformable>\n'
            f'<equality>{eq}</equality>')


def cloth_mjcf(spec: ClothSpec, layout: ObjectLayout, held_body: str | None = None) -> str:
    """The cloth as an MJCF document for ``<include file="cloth.xml"/>`` at a model's top level
    (``MjModel.from_xml_string(scene, assets={"cloth.xml": text.encode()})``); see
    :func:`cloth_sections` for the arguments."""
    return f'<mujoco model="{spec.name}">\n{cloth_sections(spec, layout, held_body)}\n</mujoco>'


def add_cloth_to_mjcf(model_xml: str, sections: str) -> str:
    """``model_xml`` with the cloth's :func:`cloth_sections` added before its closing tag.

    Raises:
        InputError: ``model_xml`` does not end with ``</mujoco>``.
    """
    end = model_xml.rstrip()
    if not end.endswith("</mujoco>"):
        raise InputError("model_xml", "an MJCF document ending with </mujoco>", repr(end[-40:]))
    return end[: -len("</mujoco>")] + sections + "\n</mujoco>"


def heap_vertices(spec: ClothSpec, layout: ObjectLayout, rng: np.random.Generator) -> np.ndarray:
    """Seeded initial vertex positions (n_vertices, 3) [m], every grid edge at its rest length.

    The edges are inextensible (equality constraints), so the start must be an isometric
    image of the flat sheet: a generalised cylinder ``x(s, w) = H(s) + w lat`` whose hem
    path ``H`` (unit speed, piecewise straight between hem vertices) lies in the vertical
    plane of the horizontal tracing direction ``d_h``. ``H`` runs straight from ``p_0``
    along the true direction to its first vertex at or beyond ``taut_length_m`` (where the
    sliding gripper first pinches), descends to the table along ``d_h`` at ``fall_angle_rad``
    below the horizontal (default pi/2, straight down; the expert traced 0.6 rad worse: see
    docs/simulator-mujoco-cloth.md), then runs along ``d_h`` in seeded pleats: hem segment
    ``i`` rises at ``alpha_i = A sin(2 pi u_i / lambda)`` (``A`` 0.9-1.4 rad, ``lambda`` 3-5
    segments, kept above the table). The fabric extends along ``lat = +-z x d_h`` on the side
    of the layout's heap (the geometric simulator's "beyond" side), or on the other side where
    that would lay it within ``base_clearance_m`` of the robot base's axis (the napkin, then 0.38 m,
    started 35 mm inside the torso on seed 2 of 0-9 and was blown out of the pinch in 4 ms);
    :func:`settle` then lets the pleats fall into a crumpled heap.
    """
    p0, d, _ = _frame(layout)
    d_h = np.array([d[0], d[1], 0.0])
    d_h = d_h / np.linalg.norm(d_h) if np.linalg.norm(d_h) > 1e-9 else np.array([0.0, -1.0, 0.0])
    z = np.array([0.0, 0.0, 1.0])
    floor = spec.table_z_m + spec.hem_thickness_m / 2 + 0.0005
    s_all = spec.along_m()
    ds = float(s_all[1] - s_all[0])
    i_taut = int(min(np.searchsorted(s_all, spec.taut_length_m - 1e-9), len(s_all) - 1))
    amp = float(rng.uniform(0.9, 1.4))
    wavelength = float(rng.uniform(3.0, 5.0)) * ds
    hem = np.empty((spec.n_along, 3))
    hem[0] = p0
    u = 0.0
    for i in range(1, spec.n_along):
        prev = hem[i - 1]
        if i <= i_taut:
            hem[i] = prev + ds * d
            continue
        height = prev[2] - floor
        if height > 1e-9 and not u:  # still falling to the table, at fall_angle_rad below d_h
            step = min(ds * math.sin(spec.fall_angle_rad), height)
            hem[i] = prev - step * z + math.sqrt(max(ds * ds - step * step, 0.0)) * d_h
            if step < ds * math.sin(spec.fall_angle_rad) - 1e-12:
                u = ds - step
            continue
        u = u + ds if u else ds
        alpha = amp * math.sin(2.0 * math.pi * (u - 0.5 * ds) / wavelength)
        alpha = max(alpha, -math.asin(min(1.0, height / ds)))  # stay above the table
        hem[i] = prev + ds * (math.cos(alpha) * d_h + math.sin(alpha) * z)
    w = spec.across_m()
    lat = np.cross(z, d_h)
    if float(np.dot(np.mean(layout.heap_xy, axis=0) - p0[:2], lat[:2])) < 0:
        lat = -lat
    if _base_distance_m(hem, lat, spec.fabric_width_m) < spec.base_clearance_m <= _base_distance_m(
            hem, -lat, spec.fabric_width_m):
        lat = -lat  # the heap's side would lay the fabric into the robot's torso
    return (hem[:, None, :] + w[None, :, None] * lat).reshape(-1, 3)


def _base_distance_m(hem: np.ndarray, lat: np.ndarray, width_m: float) -> float:
    """Least horizontal distance [m] from the robot base's vertical axis (the world origin) to the
    fabric laid from the hem points ``hem`` (n, 3) along ``lat`` over ``width_m``."""
    a, e = hem[:, :2], lat[:2] * width_m
    t = np.clip(-(a @ e) / max(float(e @ e), 1e-18), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * e, axis=1)))


def _vertex_qpos(model: Any, spec: ClothSpec) -> tuple[np.ndarray, np.ndarray]:
    """(body ids, first qpos address) of the cloth's jointed vertex bodies."""
    import mujoco

    ids, adr = [], []
    for k in range(spec.n_vertices):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{spec.name}_{k}")
        if b < 0:
            raise SimError(f"the model has no cloth body {spec.name}_{k}; was it built from this ClothSpec?")
        if model.body_jntnum[b] == 3:
            ids.append(b)
            adr.append(model.jnt_qposadr[model.body_jntadr[b]])
    return np.array(ids), np.array(adr)


def place_cloth(model: Any, data: Any, spec: ClothSpec, vertices: np.ndarray) -> None:
    """Move the cloth's vertices to ``vertices`` (n_vertices, 3) [m] at rest (qpos, zero qvel).

    Slide-joint ``qpos`` is the offset from the body's compiled (rest) position. A held or
    pinned corner keeps its place.

    Raises:
        InputError: ``vertices`` is not finite (n_vertices, 3).
    """
    import mujoco

    v = np.asarray(vertices, dtype=float)
    if v.shape != (spec.n_vertices, 3) or not np.isfinite(v).all():
        raise InputError("vertices", f"finite ({spec.n_vertices}, 3) [m]", describe_array(v))
    ids, adr = _vertex_qpos(model, spec)
    k = np.array([int(model.body(int(b)).name.rsplit("_", 1)[1]) for b in ids])
    offset = v[k] - model.body_pos[ids]
    for b, a, o in zip(ids, adr, offset):
        data.qpos[a: a + 3] = o
        dof = int(model.body_dofadr[b])
        data.qvel[dof: dof + 3] = 0.0
    mujoco.mj_forward(model, data)


def settle(model: Any, data: Any, duration_s: float = 0.5) -> None:
    """Step the model ``duration_s`` [s] of physics time: the cloth falls and comes to rest.

    From :func:`heap_vertices` the pleats have fallen after about 0.4 s (median vertex speed
    a few mm/s; single light vertices still flutter at up to ~1 m/s until about 1 s).
    """
    import mujoco

    for _ in range(int(round(duration_s / model.opt.timestep))):
        mujoco.mj_step(model, data)
