"""Two evaluations on the same scenes, compared trial by trial (runtime/evaluation/paired.py)."""
from __future__ import annotations

import math

import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.evaluation.paired import format_paired_table, mcnemar_exact_p, paired_against, paired_comparison


def _trials(outcomes: str, objects=("cable", "towel")) -> list[dict]:
    """One trial per character: 's' success, 'd' dropped; scenes alternate between the objects."""
    return [{"object": objects[i % len(objects)], "seed": 1000 + i, "outcome": "success" if ch == "s" else "object_dropping"}
            for i, ch in enumerate(outcomes)]


@pytest.mark.parametrize("b, c, expected", [(0, 0, 1.0), (6, 2, 2 * 37 / 256), (9, 1, 2 * 11 / 1024),
                                            (5, 5, 1.0), (10, 0, 2 / 1024)])
def test_the_exact_mcnemar_p_is_the_two_sided_binomial_tail(b, c, expected):
    """p = min(1, 2 · Σ_{i ≤ min(b, c)} C(b+c, i) / 2^(b+c)); symmetric in b and c."""
    assert mcnemar_exact_p(b, c) == pytest.approx(expected)
    assert mcnemar_exact_p(c, b) == pytest.approx(expected)


def test_trials_pair_by_scene_not_by_order():
    """Shuffling one side changes nothing: pairs are matched by (object, seed)."""
    a = _trials("ssssssdd")
    b = _trials("sssddddd")
    c = paired_comparison(a, list(reversed(b)))
    assert c == {"n": 8, "both": 3, "a_only": 3, "b_only": 0, "neither": 2, "p_value": pytest.approx(0.25)}
    assert paired_comparison(b, a)["b_only"] == 3


def test_different_scenes_are_refused_with_the_unmatched_ones_named():
    """Another seed or trial count gives other scenes: an InputError names them, nothing is paired."""
    a = _trials("ssss")
    b = [dict(t, seed=t["seed"] + 1) for t in _trials("ssss")]
    with pytest.raises(InputError, match=r"only in A: \[\('cable', 1000\)"):
        paired_comparison(a, b)
    with pytest.raises(InputError, match="4 vs 3 trials"):
        paired_comparison(a, a[:3])


def test_bad_trials_name_the_side_and_the_index():
    """A trial without its seed, a repeated scene, negative counts: clear errors."""
    with pytest.raises(InputError, match=r"B trials\[1\]"):
        paired_comparison(_trials("ss"), [_trials("ss")[0], {"object": "towel", "outcome": "success"}])
    with pytest.raises(InputError, match="twice"):
        paired_comparison(_trials("ss") * 2, _trials("ss") * 2)
    with pytest.raises(InputError, match="b"):
        mcnemar_exact_p(-1, 2)
    with pytest.raises(InputError, match="at least one"):
        paired_comparison([], [])


def test_the_table_has_one_row_per_method():
    """Columns: pairs, both, only A, only B, neither, p."""
    text = format_paired_table({"w/o Tactile": paired_comparison(_trials("ssssssdd"), _trials("sssddddd"))}, "Ours")
    head, _, row = text.splitlines()
    assert "Ours only" in head and row == "| w/o Tactile | 8 | 3 | 3 | 0 | 2 | 0.25 |"
    assert math.isclose(float(row.split("|")[-2]), 0.25)


def test_against_a_reference_a_mismatch_is_named_and_the_rest_are_paired():
    """paired_against: one comparison per name; other scenes go to ``unpaired`` with the reason."""
    ref = _trials("ssssdddd")
    paired, unpaired = paired_against(ref, {"same": _trials("ddssdddd"), "short": _trials("sss"), "empty": []})
    assert paired["same"]["a_only"] == 2 and paired["same"]["b_only"] == 0
    assert set(unpaired) == {"short"} and "8 vs 3 trials" in unpaired["short"]
    assert paired_against([], {"same": ref}) == ({}, {})
