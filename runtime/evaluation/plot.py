"""The evaluation figure (after the paper's Fig. 6): success rates with Wilson 95 % bars, completion, time.

Three panels, one bar per group (an object for ``vitac eval``, a variant for ``make ablation``):

1. success rate with its Wilson 95 % interval as the error bar (paper Tables I-III);
2. completion ratio ``||p_T - p_0|| / L`` (paper IV-D), mean ± sd over all trials;
3. success time [s], mean ± sd over the successful trials (paper Fig. 6 shows it beside
   the completion ratio).

matplotlib is not a runtime dependency (the robot computer does not need it): it is
imported lazily and a missing install raises :class:`PlotUnavailable` saying
``pip install matplotlib``. The figure is written atomically (temporary name, then rename).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from vitac.runtime.atomic_files import write_bytes_atomic
from vitac.runtime.errors import InputError, VitacError

__all__ = ["PlotUnavailable", "plot_outcomes", "groups_from_table"]


class PlotUnavailable(VitacError):
    """matplotlib is not installed."""

    def __init__(self, detail: str = ""):
        super().__init__("plotting needs matplotlib, which this install lacks: pip install matplotlib"
                         + (f" ({detail})" if detail else ""))


def groups_from_table(table: Mapping[str, Any], include_overall: bool = True) -> dict[str, Mapping[str, Any]]:
    """``{object: summary}`` of an outcome table, then its ``seen``/``unseen`` rows (when both were
    run) and ``overall`` last when there are several objects."""
    groups = dict(table["objects"])
    several = len(groups) > 1
    groups.update(table.get("groups") or {})
    if include_overall and several:
        groups["overall"] = table["overall"]
    return groups


def _value(summary: Mapping[str, Any], key: str) -> float:
    v = summary.get(key)
    return float("nan") if v is None else float(v)


def plot_outcomes(groups: Mapping[str, Mapping[str, Any]], path: str | Path, title: str | None = None) -> Path:
    """Write the three-panel figure of ``groups`` (name -> outcome-table summary) to ``path``.

    Args:
        groups: ordered name -> summary with ``n``, ``success_rate``, ``success_interval``,
            ``completion_ratio_mean``/``_sd``, ``success_time_mean_s``/``_sd_s``
            (:func:`vitac.runtime.evaluation.outcome.outcome_table` entries).
        path: output image; the format follows the suffix (``.png``, ``.pdf``, ``.svg``).
        title: figure title.

    Returns:
        ``path``.

    Raises:
        PlotUnavailable: matplotlib is missing.
        InputError: no groups, or a summary lacks a key.
    """
    if not groups:
        raise InputError("groups", "at least one object or variant to plot", "none")
    for name, s in groups.items():
        missing = [k for k in ("n", "success_rate", "success_interval", "completion_ratio_mean") if k not in s]
        if missing:
            raise InputError(f"groups[{name!r}]", "an outcome-table summary", f"missing {missing}")
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise PlotUnavailable(str(exc)) from None

    path = Path(path)
    names = list(groups)
    x = list(range(len(names)))
    rate = [100 * _value(groups[n], "success_rate") for n in names]
    lo = [100 * float(groups[n]["success_interval"][0]) for n in names]
    hi = [100 * float(groups[n]["success_interval"][1]) for n in names]
    rate_err = [[max(0.0, r - a) if r == r else 0.0 for r, a in zip(rate, lo)],
                [max(0.0, b - r) if r == r else 0.0 for r, b in zip(rate, hi)]]
    cr = [_value(groups[n], "completion_ratio_mean") for n in names]
    cr_sd = [0.0 if groups[n].get("completion_ratio_sd") is None else float(groups[n]["completion_ratio_sd"])
             for n in names]
    st = [_value(groups[n], "success_time_mean_s") for n in names]
    st_sd = [0.0 if groups[n].get("success_time_sd_s") is None else float(groups[n]["success_time_sd_s"])
             for n in names]
    colours = [{"overall": "#55a868", "seen": "#8172b2", "unseen": "#c44e52"}.get(n, "#4c72b0") for n in names]

    width = max(9.0, 1.2 * len(names) + 4.0)
    fig, axes = plt.subplots(1, 3, figsize=(width, 3.6), constrained_layout=True)
    ax = axes[0]
    ax.bar(x, rate, color=colours, yerr=rate_err, capsize=4, ecolor="black")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate [%] (Wilson 95 % CI)")
    ax.set_title("success rate")
    ax = axes[1]
    ax.bar(x, cr, color=colours, yerr=cr_sd, capsize=4, ecolor="black")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(r"$\|p_T - p_0\| / L$ (mean ± sd)")
    ax.set_title("completion ratio")
    ax = axes[2]
    ax.bar(x, st, color=colours, yerr=st_sd, capsize=4, ecolor="black")
    ax.set_ylabel("success time [s] (mean ± sd)")
    ax.set_title("success time")
    finite = [t + e for t, e in zip(st, st_sd) if t == t]
    ax.set_ylim(0, 1.15 * max(finite) if finite else 1.0)
    for xi, t in zip(x, st):
        if t != t:  # no successful trial: say so instead of an empty slot
            ax.text(xi, 0.02 * ax.get_ylim()[1], "no\nsuccess", ha="center", va="bottom", fontsize=7, color="grey")
    ticks = [f"{n}\n(n={groups[n]['n']})" for n in names]
    for ax in axes:
        ax.set_xticks(x)
        ax.set_xticklabels(ticks, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    if title:
        fig.suptitle(title)
    try:
        write_bytes_atomic(path, lambda f: fig.savefig(f, format=path.suffix[1:].lower() or "png", dpi=120),
                           make_parents=True)
    finally:
        plt.close(fig)
    return path
