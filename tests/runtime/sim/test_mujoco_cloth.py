"""MuJoCo flex cloth with a hem: builds, settles, holds, pinches, slides and is seeded (issue 17)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from vitac.runtime.errors import InputError, SimError  # noqa: E402
from vitac.runtime.sim.layout import sample_layout  # noqa: E402
from vitac.runtime.sim.mujoco import cloth as C  # noqa: E402
from vitac.runtime.sim.mujoco import cloth_state as S  # noqa: E402
from vitac.runtime.sim.objects import get_preset  # noqa: E402
from vitac.runtime.sim.sim_config import SimConfig  # noqa: E402

GRIP_N = 3.0
PAD_HALF = (0.008, 0.012, 0.008)  # (normal, along the hem, height) [m]
PAD_X = 0.011  # pad centre from the hem at the start: 1 mm clear of the 2 mm hem radius [m]


def _layout(obj: str, seed: int, straight: bool = False):
    preset = get_preset(obj)
    layout = sample_layout(preset, SimConfig(), np.random.default_rng(seed))
    if straight:  # hem along the nominal direction: fingers close along world x
        layout = dataclasses.replace(layout, direction=layout.nominal_direction, yaw_rad=0.0, pitch_rad=0.0)
    return layout


def _scene(spec: C.ClothSpec, layout, fingers: bool = True, held: bool = True, held_kp: float = 2000.0) -> str:
    """Table (priority 2: its own friction 0.5 on the cloth), a held point on slide joints
    (position-servoed with gain ``held_kp`` [N/m]), a carriage with two box fingers on slide joints closed by force,
    at the hem ``taut_length_m`` from ``p_0``; collision bits as the engine's."""
    p0 = np.asarray(layout.p0)
    pa = p0 + spec.taut_length_m * np.asarray(layout.direction)
    held_xml = (f'<body name="left_tcp" pos="{C._f(p0)}" gravcomp="1">'
                '<joint name="hx" type="slide" axis="1 0 0"/><joint name="hy" type="slide" axis="0 1 0"/>'
                '<joint name="hz" type="slide" axis="0 0 1"/>'
                '<inertial pos="0 0 0" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/></body>') if held else ""
    pad = (f'<geom name="pad_{{s}}" type="box" size="{C._f(PAD_HALF)}" pos="{{x}} 0 -0.004" friction="0.1 0.005 0.0001" '
           'contype="16" conaffinity="8" rgba="0.8 0.8 0.8 1"/>')
    grip_xml = (f'<body name="grip" pos="{C._f(pa)}" gravcomp="1"><inertial pos="0 0 0" mass="0.5" diaginertia="1e-3 1e-3 1e-3"/>'
                '<joint name="gx" type="slide" axis="1 0 0"/><joint name="gy" type="slide" axis="0 1 0"/>'
                '<joint name="gz" type="slide" axis="0 0 1"/>'
                '<body name="fa"><joint name="fa" type="slide" axis="-1 0 0" range="-0.02 0.02" limited="true" damping="30"/>'
                '<inertial pos="0 0 0" mass="0.03" diaginertia="1e-5 1e-5 1e-5"/>'
                + pad.format(s="a", x=PAD_X) + '</body>'
                '<body name="fb"><joint name="fb" type="slide" axis="1 0 0" range="-0.02 0.02" limited="true" damping="30"/>'
                '<inertial pos="0 0 0" mass="0.03" diaginertia="1e-5 1e-5 1e-5"/>'
                + pad.format(s="b", x=-PAD_X) + '</body></body>') if fingers else ""
    act = ""
    if held:
        kv = 2.0 * (0.05 * held_kp) ** 0.5  # critically damped 0.05 kg
        act += "".join(f'<position joint="h{a}" kp="{held_kp}" kv="{kv:.3g}"/>' for a in "xyz")
    if fingers:
        act += "".join(f'<position joint="g{a}" kp="4000" kv="120"/>' for a in "xyz")
        act += '<motor name="ma" joint="fa"/><motor name="mb" joint="fb"/>'
    scene = f"""<mujoco><option timestep="0.002" integrator="Euler" cone="elliptic"/>
<worldbody><geom name="table" type="plane" size="1 1 0.1" contype="1" conaffinity="8" priority="2" friction="0.5 0.005 0.0001"/>{held_xml}{grip_xml}</worldbody>
<actuator>{act}</actuator></mujoco>"""
    return C.add_cloth_to_mjcf(scene, C.cloth_sections(spec, layout, "left_tcp" if held else None))


def _build(spec, layout, seed=1, **kw):
    m = mujoco.MjModel.from_xml_string(_scene(spec, layout, **kw))
    d = mujoco.MjData(m)
    C.place_cloth(m, d, spec, C.heap_vertices(spec, layout, np.random.default_rng(seed)))
    return m, d


def _pad_contacts(m, d) -> int:
    """Number of contacts between the finger pads and the cloth that touch (penetrate)."""
    pads = {m.geom("pad_a").id, m.geom("pad_b").id}
    flexes = set(range(m.nflex))
    n = 0
    for c in d.contact[: d.ncon]:
        touching = c.dist < 0.0  # the cloth's margin also reports near misses
        if touching and (c.geom[0] in pads or c.geom[1] in pads) and (c.flex[0] in flexes or c.flex[1] in flexes):
            n += 1
    return n


def _pinched(m, d) -> bool:
    """Whether both finger pads touch the cloth (it is squeezed between them)."""
    touching = set()
    for c in d.contact[: d.ncon]:
        if c.dist < 0.0 and (c.flex[0] >= 0 or c.flex[1] >= 0):
            touching.update(int(g) for g in c.geom)
    return m.geom("pad_a").id in touching and m.geom("pad_b").id in touching


def _pad_force_n(m, d) -> float:
    """Total normal force [N] the cloth presses on the finger pads."""
    pads = {m.geom("pad_a").id, m.geom("pad_b").id}
    f6, total = np.zeros(6), 0.0
    for i, c in enumerate(d.contact[: d.ncon]):
        if c.geom[0] in pads or c.geom[1] in pads:
            mujoco.mj_contactForce(m, d, i, f6)
            total += f6[0]
    return total


def _grip(d, force_n: float) -> None:
    """Both fingers pushed toward the hem by ``force_n`` [N] (negative: opened)."""
    d.actuator("ma").ctrl[0] = force_n
    d.actuator("mb").ctrl[0] = force_n


def _slide(m, d, direction, speed_mps: float, duration_s: float, sample_every: int = 25):
    """Move the carriage from its current target along ``direction`` at ``speed_mps``; returns
    whether a pad touched the cloth and whether both did (:func:`_pinched`), sampled every
    ``sample_every`` steps."""
    ids = [m.actuator(i).id for i in range(m.nu) if m.actuator(i).trnid[0] in
           (m.joint("gx").id, m.joint("gy").id, m.joint("gz").id)]
    start = np.array([d.ctrl[a] for a in ids])
    steps = int(round(duration_s / m.opt.timestep))
    touch, both = [], []
    for k in range(steps):
        off = start + speed_mps * (k + 1) * m.opt.timestep * np.asarray(direction)
        for a, o in zip(ids, off):
            d.ctrl[a] = o
        mujoco.mj_step(m, d)
        if k % sample_every == 0:
            touch.append(_pad_contacts(m, d) > 0)
            both.append(_pinched(m, d))
    return np.array(touch), np.array(both)


def test_spec_from_presets_and_refuses_1d():
    """Towel, cloth and napkin give specs with the preset's length, mass and a 2-4 mm hem; a rod is refused."""
    for name in ("towel", "cloth", "napkin"):
        p = get_preset(name)
        s = C.ClothSpec.from_preset(name)
        assert s.length_m == p.length_m and s.friction == p.friction
        assert s.mass_kg == pytest.approx(p.mass_per_length_kg_m * p.length_m)
        assert 0.002 <= s.hem_thickness_m <= 0.004 and s.fabric_thickness_m < s.hem_thickness_m
        assert s.hem_young_pa > s.young_pa
    assert C.ClothSpec.from_preset("napkin").young_pa != C.ClothSpec.from_preset("towel").young_pa
    with pytest.raises(SimError, match="2d"):
        C.ClothSpec.from_preset("cable")


def test_fragment_compiles_in_a_minimal_scene_and_as_an_include():
    """The sections compile beside a table, a held body and two fingers; the include document compiles too."""
    spec = C.ClothSpec.from_preset("towel")
    layout = _layout("towel", 0)
    m = mujoco.MjModel.from_xml_string(_scene(spec, layout))
    assert m.nflex == 3 and m.neq == 3  # fabric, hem, band; two edge constraints and the held corner
    assert len(S.hem_body_ids(m)) == spec.n_along
    top = '<mujoco><worldbody><geom type="plane" size="1 1 .1"/></worldbody><include file="cloth.xml"/></mujoco>'
    m2 = mujoco.MjModel.from_xml_string(top, {"cloth.xml": C.cloth_mjcf(spec, layout).encode()})
    assert m2.nflex == 3 and m2.body("cloth_0").jntnum == 0  # no held body: the corner is pinned at p_0
    with pytest.raises(InputError):
        C.add_cloth_to_mjcf("<mujoco>", "")


def test_cloth_settles_on_the_table_without_exploding():
    """After 0.6 s the vertices are finite, above the table (95 % within 1 mm, all within 4 mm:
    folds where inextensible edges fight the contacts), nearly at rest (median speed < 2 cm/s)
    and the corner is where the held body holds it."""
    for name in ("towel", "cloth", "napkin"):
        spec = C.ClothSpec.from_preset(name)
        layout = _layout(name, 3)
        m, d = _build(spec, layout, fingers=False)
        C.settle(m, d, 0.6)
        pts = S.cloth_points(m, d)
        assert np.isfinite(pts).all() and np.isfinite(d.qvel).all()
        assert pts[:, 2].min() > spec.table_z_m - 0.004
        assert np.quantile(pts[:, 2], 0.05) > spec.table_z_m - 0.001
        assert np.median(np.abs(d.qvel)) < 0.02 and np.abs(d.qvel).max() < 3.0
        assert np.linalg.norm(pts[0] - d.body("left_tcp").xpos) < 0.002  # held by the connect constraint
        assert np.linalg.norm(pts[0] - layout.p0) < 0.01  # the servoed held body stays near p_0


def test_hem_points_are_ordered_and_their_arc_length_is_the_presets():
    """The hem runs from p_0 to the free end; its length equals the preset's within 3 % after settling."""
    spec = C.ClothSpec.from_preset("cloth")
    layout = _layout("cloth", 5)
    m, d = _build(spec, layout, fingers=False)
    C.settle(m, d, 0.5)
    h = S.hem_points(m, d)
    assert h.shape == (spec.n_along, 3)
    assert np.linalg.norm(h[0] - layout.p0) < 0.01
    np.testing.assert_allclose(S.hem_free_end(m, d), h[-1])
    assert S.hem_length(m, d) == pytest.approx(spec.length_m, rel=0.03)
    arc = S.hem_rest_arc(m)
    assert np.all(np.diff(arc) > 0) and arc[-1] == pytest.approx(spec.length_m, rel=1e-4)
    assert S.hem_arc_length(m, d, h[0]) == pytest.approx(0.0, abs=1e-9)
    assert S.hem_arc_length(m, d, h[-1]) == pytest.approx(spec.length_m, rel=1e-4)
    mid = 0.5 * (h[4] + h[5])
    assert S.hem_arc_length(m, d, mid) == pytest.approx(0.5 * (arc[4] + arc[5]), abs=0.002)
    with pytest.raises(InputError):
        S.hem_arc_length(m, d, np.array([np.nan, 0, 0]))


def test_pulling_the_held_end_makes_the_cloth_follow():
    """Raising the held body by 15 cm lifts the held corner with it and the hem near it off the table."""
    spec = C.ClothSpec.from_preset("towel")
    layout = _layout("towel", 2)
    m, d = _build(spec, layout, fingers=False)
    C.settle(m, d, 0.3)
    before = S.hem_points(m, d)
    for k in range(300):  # 0.6 s: ramp to +0.15 m in 0.4 s, hold
        d.actuator(2).ctrl[0] = 0.15 * min(1.0, (k + 1) / 200)
        mujoco.mj_step(m, d)
    after = S.hem_points(m, d)
    assert np.linalg.norm(after[0] - d.body("left_tcp").xpos) < 0.003
    assert after[0, 2] - before[0, 2] > 0.12
    assert after[:4, 2].mean() - before[:4, 2].mean() > 0.08
    assert np.isfinite(S.cloth_points(m, d)).all()


def test_pinched_hem_keeps_contact_while_sliding_and_loses_it_when_released():
    """Two fingers at 3 N press the hem with about the grip force and keep touching it over a 1 s
    slide along it (> 90 % of the time, both pads > 60 %; the pinch moves along the hem); opened, they no longer pinch it (one pad may still
    touch the cloth draped against it)."""
    spec = C.ClothSpec.from_preset("towel")
    layout = _layout("towel", 4, straight=True)
    m, d = _build(spec, layout)
    _grip(d, GRIP_N)
    C.settle(m, d, 0.3)
    assert _pad_contacts(m, d) > 0
    assert _pad_force_n(m, d) > 2 * 0.8 * GRIP_N  # both pads, each about the grip force
    arc0 = S.hem_arc_length(m, d, d.body("grip").xpos)
    touch, pinched = _slide(m, d, layout.direction, 0.05, 1.0, sample_every=5)
    assert touch.mean() > 0.9 and pinched.mean() > 0.6
    arc1 = S.hem_arc_length(m, d, d.body("grip").xpos)
    assert arc1 - arc0 > 0.01  # the fingers moved along the hem (traced), not only with it
    _grip(d, -2.0)
    C.settle(m, d, 0.1)
    pinched = []
    for _ in range(20):  # the next 0.2 s
        C.settle(m, d, 0.01)
        pinched.append(_pinched(m, d))
    assert not any(pinched)
    assert d.joint("fa").qpos[0] < -0.005 and d.joint("fb").qpos[0] < -0.005  # opened


def _dragged_m(friction: float) -> float:
    """How far [m] a 3 N pinch sliding 6 cm along the hem drags the held corner, held by a soft
    100 N/m spring (a loose hold), along the slide."""
    spec = C.ClothSpec.from_preset("towel", friction=friction)
    layout = _layout("towel", 4, straight=True)
    m, d = _build(spec, layout, held_kp=100.0)
    _grip(d, GRIP_N)
    C.settle(m, d, 0.3)
    before = S.hem_points(m, d)[0]
    touch, _ = _slide(m, d, layout.direction, 0.1, 0.6)
    assert touch.mean() > 0.9  # in the fingers throughout
    return float((S.hem_points(m, d)[0] - before) @ np.asarray(layout.direction))


def test_higher_friction_drags_more_cloth_along():
    """A 6 cm slide at friction 1.2 drags the loosely held cloth at least 1 cm further than at 0.15."""
    low, high = _dragged_m(0.15), _dragged_m(1.2)
    assert high - low > 0.01, (low, high)


def test_seeded_layout_is_deterministic_and_differs_across_seeds():
    """Same seed: the same heap (and the same settled cloth); another seed: a different heap."""
    spec = C.ClothSpec.from_preset("napkin")
    a = C.heap_vertices(spec, _layout("napkin", 7), np.random.default_rng(7))
    b = C.heap_vertices(spec, _layout("napkin", 7), np.random.default_rng(7))
    c = C.heap_vertices(spec, _layout("napkin", 8), np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.02
    rest = C.rest_vertices(spec, _layout("napkin", 7))
    edges = [(k, k + 1) for k in range(spec.n_vertices) if (k + 1) % spec.n_across] + \
            [(k, k + spec.n_across) for k in range(spec.n_vertices - spec.n_across)]
    i, j = np.array(edges).T
    assert np.all(np.linalg.norm(a[i] - a[j], axis=1) <= np.linalg.norm(rest[i] - rest[j], axis=1) + 1e-9)
    settled = []
    for _ in range(2):
        m, d = _build(spec, _layout("napkin", 7), seed=7, fingers=False)
        C.settle(m, d, 0.2)
        settled.append(S.cloth_points(m, d))
    np.testing.assert_array_equal(settled[0], settled[1])


def test_place_cloth_refuses_bad_vertices():
    """place_cloth names the array when its shape or values are wrong."""
    spec = C.ClothSpec.from_preset("cloth")
    m, d = _build(spec, _layout("cloth", 0), fingers=False)
    with pytest.raises(InputError, match="vertices"):
        C.place_cloth(m, d, spec, np.zeros((3, 3)))


def test_untraced_hem_leaves_the_taut_part_at_the_fall_angle():
    """Past the taut part the laid-out hem descends along the tracing direction at ``fall_angle_rad``
    below the horizontal (pi/2: straight down), every hem segment at its rest length."""
    for angle in (0.6, np.pi / 2):
        spec = C.ClothSpec.from_preset("towel", fall_angle_rad=angle)
        layout = _layout("towel", 3, straight=True)
        hem = C.heap_vertices(spec, layout, np.random.default_rng(3))[:: spec.n_across]
        i = int(np.searchsorted(spec.along_m(), spec.taut_length_m - 1e-9))
        seg = hem[i + 1] - hem[i]
        assert np.arctan2(-seg[2], np.linalg.norm(seg[:2])) == pytest.approx(angle, abs=1e-6)
        ds = spec.along_m()[1]
        np.testing.assert_allclose(np.linalg.norm(np.diff(hem, axis=0), axis=1), ds, rtol=1e-9)


def test_fabric_is_laid_on_the_side_away_from_the_robot_torso():
    """With the layout's heap toward the robot base, the napkin's fabric is laid on the other side of
    the hem, clear of the base axis by ``base_clearance_m``; with no clearance asked, on the heap's side."""
    layout = _layout("napkin", 2)
    toward_base = layout.heap_xy * np.array([0.0, 1.0]) + np.array([0.05, 0.0])  # heap near x = 0.05 m
    layout = dataclasses.replace(layout, heap_xy=toward_base)
    spec = C.ClothSpec.from_preset("napkin")
    v = C.heap_vertices(spec, layout, np.random.default_rng(2))
    assert np.linalg.norm(v[:, :2], axis=1).min() >= spec.base_clearance_m
    near = C.heap_vertices(spec.model_copy(update={"base_clearance_m": 0.0}), layout, np.random.default_rng(2))
    assert np.linalg.norm(near[:, :2], axis=1).min() < spec.base_clearance_m
    def across_x(x):  # x extent of each row from its hem vertex to the far edge [m]
        rows = x.reshape(spec.n_along, spec.n_across, 3)
        return rows[:, -1, 0] - rows[:, 0, 0]
    assert (across_x(v) > 0.3).all() and (across_x(near) < -0.3).all()


def _exit_angle_rad(name: str, seed: int, **overrides) -> float:
    """Angle below the horizontal [rad] of the hem segment leaving a 3 N pinch at the taut length, settled 0.8 s."""
    spec = C.ClothSpec.from_preset(name, **overrides)
    layout = _layout(name, seed, straight=True)
    m, d = _build(spec, layout, seed=seed)
    _grip(d, GRIP_N)
    C.settle(m, d, 0.8)
    assert _pinched(m, d)
    h = S.hem_points(m, d)
    i = int(np.searchsorted(spec.along_m(), spec.taut_length_m - 1e-9))
    seg = h[i + 1] - h[i]
    return float(np.arctan2(-seg[2], np.linalg.norm(seg[:2])))


def test_hem_laid_along_the_tracing_direction_leaves_the_pinch_at_a_shallower_angle():
    """A towel hem laid out descending at 0.6 rad leaves the 3 N pinch, settled, at least 0.2 rad
    shallower than one laid straight down (measured 50-56 against 66-69 degrees)."""
    along = _exit_angle_rad("towel", 1, fall_angle_rad=0.6)
    down = _exit_angle_rad("towel", 1, fall_angle_rad=np.pi / 2)
    assert along < down - 0.2, (np.degrees(along), np.degrees(down))
