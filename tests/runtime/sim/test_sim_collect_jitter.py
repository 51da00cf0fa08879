"""Length jitter of the demonstrations: seeded, shorter only, bounded, and what the episode records."""
from __future__ import annotations

import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.sim.collect import collect_episode, traced_preset
from vitac.runtime.sim.objects import get_preset


def test_traced_length_is_seeded_shorter_and_bounded():
    base = get_preset("cable").length_m
    lengths = [traced_preset("cable", s, 0.15).length_m for s in range(200)]
    assert all(0.85 * base - 1e-12 <= x <= base for x in lengths)
    assert max(lengths) - min(lengths) > 0.1 * base            # it really varies
    assert traced_preset("cable", 7, 0.15).length_m == traced_preset("cable", 7, 0.15).length_m
    assert traced_preset("cable", 7, 0.0) is get_preset("cable")
    with pytest.raises(InputError, match="length_jitter"):
        traced_preset("cable", 0, 0.8)


def test_a_jittered_demonstration_records_and_succeeds_on_its_own_length(tmp_path):
    """The episode's preset, the simulator's truth and the expert all use the shortened length."""
    from vitac.runtime.episode import Episode

    path = collect_episode("rope", 12345, tmp_path, image_size=64, tactile_size=96, length_jitter=0.15)
    expected = traced_preset("rope", 12345, 0.15).length_m
    with Episode.open(path) as ep:
        assert ep.meta.extra["preset"]["length_m"] == pytest.approx(expected)
        assert ep.outcome["outcome"] == "success"
        assert float(ep.sim["length_m"][0]) == pytest.approx(expected)
