"""Two policies on the same scenes: a paired comparison of their trials (exact McNemar test).

``vitac eval`` derives every trial's scene from ``(seed, object, index)``
(:mod:`~vitac.runtime.evaluation.seeds`), so two evaluations with the same ``--seed`` and
objects run the same scenes, and their trials pair by ``(object, scene seed)``. On ``n``
pairs let ``b`` be the scenes only policy A traces, ``c`` those only B traces. Under "A and
B succeed equally often" each discordant scene is A's with probability 1/2, so the exact
two-sided McNemar p-value is

    p = min(1, 2 · Σ_{i=0}^{min(b, c)} C(b + c, i) / 2^(b + c))

(``p = 1`` when ``b = c = 0``). Pairing removes the scene-to-scene variation that two
separate Wilson intervals carry: at the paper's 40 trials per variant (Table I, section V-B)
two 60 % and 50 % rates overlap widely, while ``b = 6, c = 2`` on the same scenes gives
p = 0.29 and ``b = 9, c = 1`` gives p = 0.021.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from vitac.runtime.errors import InputError

__all__ = ["mcnemar_exact_p", "paired_comparison", "paired_against", "format_paired_table"]


def mcnemar_exact_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value for ``b`` and ``c`` discordant pairs (see the module)."""
    for name, value in (("b", b), ("c", c)):
        if int(value) != value or value < 0:
            raise InputError(name, "a non-negative integer (discordant pairs)", repr(value))
    n = int(b) + int(c)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2 ** n
    return min(1.0, 2.0 * tail)


def _by_scene(trials: Iterable[Mapping[str, Any]], which: str) -> dict[tuple[str, int], bool]:
    out: dict[tuple[str, int], bool] = {}
    for i, t in enumerate(trials):
        try:
            key = (str(t["object"]), int(t["seed"]))
            success = t["outcome"] == "success"
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{which} trials[{i}]", "a trial with 'object', 'seed' and 'outcome'", repr(t)) from exc
        if key in out:
            raise InputError(f"{which} trials", "one trial per (object, seed)", f"{key} twice")
        out[key] = success
    return out


def paired_comparison(trials_a: Iterable[Mapping[str, Any]], trials_b: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Pair two evaluations' trials by ``(object, seed)`` and count concordant / discordant scenes.

    Args:
        trials_a: policy A's trials (``vitac eval``'s ``trials``: ``object``, ``seed``, ``outcome``).
        trials_b: policy B's trials on the same scenes.

    Returns:
        ``{"n", "both", "a_only", "b_only", "neither", "p_value"}``: pairs, scenes both /
        only A / only B / neither traced, and the exact McNemar p-value of ``a_only`` vs ``b_only``.

    Raises:
        InputError: a trial lacks its fields, a scene appears twice, or the two sets of scenes
            differ (the first few of each side's unmatched scenes are named: evaluate both with
            the same ``--seed``, objects and ``--trials``).
    """
    a, b = _by_scene(trials_a, "A"), _by_scene(trials_b, "B")
    if a.keys() != b.keys():
        only_a = sorted(a.keys() - b.keys())[:3]
        only_b = sorted(b.keys() - a.keys())[:3]
        raise InputError("trials", "the same scenes (object, seed) in both evaluations",
                         f"{len(a)} vs {len(b)} trials; only in A: {only_a}, only in B: {only_b}")
    if not a:
        raise InputError("trials", "at least one paired trial", "none")
    both = sum(a[k] and b[k] for k in a)
    a_only = sum(a[k] and not b[k] for k in a)
    b_only = sum(b[k] and not a[k] for k in a)
    return {"n": len(a), "both": both, "a_only": a_only, "b_only": b_only,
            "neither": len(a) - both - a_only - b_only, "p_value": mcnemar_exact_p(a_only, b_only)}


def paired_against(reference: list[Mapping[str, Any]], others: Mapping[str, list[Mapping[str, Any]]]
                   ) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """Each of ``others`` (name -> trials) against ``reference``'s trials, scene by scene.

    Returns:
        ``(paired, unpaired)``: name -> :func:`paired_comparison` (reference first), and name ->
        why it could not be paired (other scenes, e.g. a resumed run evaluated with another
        ``--trials``), so one mismatch does not cost the other comparisons. Empty trial lists
        (on either side) are skipped.
    """
    paired: dict[str, dict[str, Any]] = {}
    unpaired: dict[str, str] = {}
    for name, trials in others.items():
        if not reference or not trials:
            continue
        try:
            paired[name] = paired_comparison(reference, trials)
        except InputError as exc:
            unpaired[name] = str(exc)
    return paired, unpaired


def format_paired_table(comparisons: Mapping[str, Mapping[str, Any]], a_name: str) -> str:
    """Markdown rows ``B | pairs | both | only A | only B | neither | p`` for each B against A.

    Args:
        comparisons: B's name -> :func:`paired_comparison` (A first, B second).
        a_name: A's name, for the column heads.
    """
    lines = [f"| Methods | Paired scenes | Both traced | {a_name} only | Method only | Neither | Exact McNemar p |",
             "|" + "---|" * 7]
    for name, c in comparisons.items():
        lines.append(f"| {name} | {c['n']} | {c['both']} | {c['a_only']} | {c['b_only']} | {c['neither']} "
                     f"| {c['p_value']:.3g} |")
    return "\n".join(lines)
