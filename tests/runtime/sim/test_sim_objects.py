"""Object presets: the paper's seen/unseen objects, plausible figures, validation."""
from __future__ import annotations

import pytest

from vitac.runtime.errors import ConfigError, SimError
from vitac.runtime.config import build_config
from vitac.runtime.sim.objects import PRESETS, SEEN_OBJECTS, UNSEEN_OBJECTS, ObjectPreset, get_preset


def test_presets_are_the_papers_objects():
    """Seen = shoelace, cable (1D), towel, cloth (2D); unseen = rope (1D), napkin (2D)."""
    assert SEEN_OBJECTS == ("shoelace", "cable", "towel", "cloth")
    assert UNSEEN_OBJECTS == ("rope", "napkin")
    assert set(PRESETS) == set(SEEN_OBJECTS + UNSEEN_OBJECTS)
    kinds = {n: PRESETS[n].kind for n in PRESETS}
    assert kinds == {"shoelace": "1d", "cable": "1d", "rope": "1d", "towel": "2d", "cloth": "2d", "napkin": "2d"}
    assert all(PRESETS[n].seen for n in SEEN_OBJECTS) and not any(PRESETS[n].seen for n in UNSEEN_OBJECTS)


def test_preset_figures_are_plausible_and_traceable():
    """Lengths fit the 0.45 m corridor; the towel is the longest and heaviest 2D object; imprints <= 6 mm."""
    for p in PRESETS.values():
        assert 0.25 <= p.length_m <= 0.45
        assert p.width_m <= 0.006 and p.thickness_m <= 0.006
        assert (p.fabric_width_m > 0) == (p.kind == "2d")
    fabrics = [PRESETS[n] for n in ("towel", "cloth", "napkin")]
    assert max(fabrics, key=lambda p: p.length_m).name == "towel"
    assert max(fabrics, key=lambda p: p.mass_per_length_kg_m).name == "towel"


def test_unseen_objects_differ_from_every_seen_one():
    """Issue 17: each unseen preset differs from every seen one in length (>= 2 cm), colour,
    tactile texture and friction; on MuJoCo in Young's modulus too."""
    from vitac.runtime.sim.mujoco.cloth import CLOTH_MATERIALS
    from vitac.runtime.sim.mujoco.config import ROD_PHYSICS

    young = {**{n: r.young_pa for n, r in ROD_PHYSICS.items()}, **{n: m[0] for n, m in CLOTH_MATERIALS.items()}}
    for u in UNSEEN_OBJECTS:
        for s in SEEN_OBJECTS:
            a, b = PRESETS[u], PRESETS[s]
            assert abs(a.length_m - b.length_m) >= 0.02 - 1e-9, (u, s)
            assert a.colour_rgb != b.colour_rgb and a.tip_colour_rgb != b.tip_colour_rgb, (u, s)
            assert a.texture != b.texture and a.friction != b.friction, (u, s)
            assert young[u] != young[s], (u, s)


def test_unknown_preset_is_a_sim_error_listing_the_known_ones():
    """get_preset of an unknown name raises SimError naming the known presets."""
    with pytest.raises(SimError, match="shoelace"):
        get_preset("spaghetti")


def test_preset_validation_names_the_bad_field():
    """A 1D preset with a fabric width, or a bad colour, is refused with the field named."""
    good = PRESETS["cable"].model_dump()
    with pytest.raises(ConfigError, match="fabric_width_m"):
        build_config(ObjectPreset, {**good, "fabric_width_m": 0.2})
    with pytest.raises(ConfigError, match="length_m"):
        build_config(ObjectPreset, {**good, "length_m": -1.0})
