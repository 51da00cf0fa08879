"""Trial outcomes of a tracing run: the one classifier used by sim, eval and reports (paper IV-D).

The paper's five outcome classes (section IV-D, "Task Evaluation Metrics") and its two
extra metrics, decided from a handful of facts about a trial:

- **success**: the gripper followed the object to the terminal end and holds it there
  (the final contact point lies within the final 5 % of the length);
- **robot collision**: the robot collided with the object or itself and cannot recover;
- **early stopping**: the gripper stopped short of the final 5 % but still holds the object;
- **over-tracing**: the gripper reached the final 5 % but failed to keep the grasp;
- **object dropping**: the grasp was lost before the gripper reached the final 5 %.

Precedence (the paper's classes overlap; this order makes them a partition):

1. ``collision`` -> robot collision, whatever else happened (a collision ends the trial).
2. Grasp lost (``holding_at_end`` false or ``lost_at_arc_m`` given) -> over-tracing if the
   furthest arc position reached, up to the loss, lies in the final 5 %
   (``max_arc >= (1 - final_fraction) * L``), else object dropping.
3. Still holding -> success if the *final* arc position lies in the final 5 %, else early
   stopping (a gripper that reached the end and then slid back out of the final 5 % has not
   "maintained the grasp there").

The final-5 % boundary is inclusive: a final contact exactly at ``0.95 L`` is a success.

Metrics: the *completion ratio* is ``||p_T - p_0|| / L`` with ``p_T`` the final contact
point, or the point where the grasp was lost (paper IV-D), clipped to ``[0, 1]``; in the
simulator the traced segment is taut, so the arc position equals ``||p_T - p_0||``. The
*success time* is the time from the start to the stop (the task complete; a recording may
go on holding still after it), for successful trials only.

Rates are reported with Wilson score 95 % intervals, as in the paper's tables.
Pure numpy; JSON-friendly dictionaries throughout.
"""
from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from vitac.runtime.errors import InputError

__all__ = [
    "Outcome",
    "OUTCOMES",
    "TrialResult",
    "classify_outcome",
    "completion_ratio",
    "evaluate_trial",
    "wilson_interval",
    "group_members",
    "outcome_table",
    "format_outcome_table",
]

#: Tolerance on arc positions [m] when comparing against the final-5 % boundary.
_ARC_TOL_M = 1e-9


class Outcome(str, enum.Enum):
    """The five outcome classes of paper section IV-D."""

    SUCCESS = "success"
    ROBOT_COLLISION = "robot_collision"
    EARLY_STOPPING = "early_stopping"
    OVER_TRACING = "over_tracing"
    OBJECT_DROPPING = "object_dropping"

    @property
    def label(self) -> str:
        """Human-readable name as in the paper's tables ("Early stopping")."""
        return self.value.replace("_", " ").capitalize()


#: Outcomes in the column order of the paper's tables.
OUTCOMES: tuple[Outcome, ...] = (Outcome.SUCCESS, Outcome.ROBOT_COLLISION, Outcome.EARLY_STOPPING,
                                 Outcome.OVER_TRACING, Outcome.OBJECT_DROPPING)


def _finite(name: str, value: float, minimum: float | None = None) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(name, "a finite number", repr(value)) from None
    if not math.isfinite(x):
        raise InputError(name, "a finite number", repr(value))
    if minimum is not None and x < minimum - _ARC_TOL_M:
        raise InputError(name, f">= {minimum}", repr(value))
    return x


def _check_fraction(final_fraction: float) -> float:
    f = _finite("final_fraction", final_fraction)
    if not 0.0 < f < 1.0:
        raise InputError("final_fraction", "a fraction in (0, 1)", repr(final_fraction))
    return f


def classify_outcome(max_arc_reached_m: float, final_arc_m: float, length_m: float,
                     holding_at_end: bool, collision: bool, lost_at_arc_m: float | None,
                     final_fraction: float = 0.05) -> Outcome:
    """The outcome class of one trial (paper IV-D; precedence in the module docstring).

    Args:
        max_arc_reached_m: furthest arc position of the contact from ``p_0`` reached during the
            trial in [m] (before any loss of grasp).
        final_arc_m: arc position of the final contact point ``p_T`` from ``p_0`` in [m].
        length_m: object length ``L`` in [m] (the traceable length from ``p_0`` to the end).
        holding_at_end: whether the sliding gripper still holds the object at the end.
        collision: whether the robot collided with the object or itself unrecoverably.
        lost_at_arc_m: arc position in [m] where the grasp was lost, or None if it never was.
        final_fraction: the terminal fraction of the length that counts as "the end" (0.05).

    Returns:
        The :class:`Outcome`.

    Raises:
        InputError: a non-finite or negative position, a non-positive length, a fraction
            outside (0, 1), or ``holding_at_end`` true together with a loss position.
    """
    length = _finite("length_m", length_m)
    if length <= 0.0:
        raise InputError("length_m", "a positive object length [m]", repr(length_m))
    f = _check_fraction(final_fraction)
    reached = _finite("max_arc_reached_m", max_arc_reached_m, 0.0)
    final = _finite("final_arc_m", final_arc_m, 0.0)
    lost = None if lost_at_arc_m is None else _finite("lost_at_arc_m", lost_at_arc_m, 0.0)
    if holding_at_end and lost is not None:
        raise InputError("holding_at_end", "False when lost_at_arc_m is given (the grasp was lost)",
                         f"True with lost_at_arc_m={lost_at_arc_m!r}")
    threshold = (1.0 - f) * length - _ARC_TOL_M
    if collision:
        return Outcome.ROBOT_COLLISION
    if not holding_at_end:
        furthest = max(reached, lost if lost is not None else final)
        return Outcome.OVER_TRACING if furthest >= threshold else Outcome.OBJECT_DROPPING
    return Outcome.SUCCESS if final >= threshold else Outcome.EARLY_STOPPING


def completion_ratio(final_arc_m: float, length_m: float, lost_at_arc_m: float | None = None) -> float:
    """Completion ratio ``||p_T - p_0|| / L`` in [0, 1] (paper IV-D).

    Args:
        final_arc_m: distance of the final contact point from ``p_0`` in [m].
        length_m: object length ``L`` in [m].
        lost_at_arc_m: where the grasp was lost [m]; when given it is ``p_T``.

    Raises:
        InputError: non-finite values or a non-positive length.
    """
    length = _finite("length_m", length_m)
    if length <= 0.0:
        raise InputError("length_m", "a positive object length [m]", repr(length_m))
    arc = _finite("final_arc_m", final_arc_m) if lost_at_arc_m is None else _finite("lost_at_arc_m", lost_at_arc_m)
    return float(np.clip(arc / length, 0.0, 1.0))


@dataclasses.dataclass(frozen=True)
class TrialResult:
    """One classified trial.

    Attributes:
        object: object preset name ("shoelace").
        seed: the trial's seed (or episode index for real runs).
        outcome: the :class:`Outcome`.
        completion_ratio: ``||p_T - p_0|| / L`` in [0, 1].
        success_time_s: time to complete the task in [s] (start to stop) when successful, else None.
        duration_s: trial duration from start to end in [s] (the recorded length).
        reason: one line saying why the trial ended / was classified so.
    """

    object: str
    seed: int
    outcome: Outcome
    completion_ratio: float
    success_time_s: float | None
    duration_s: float
    reason: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "outcome", Outcome(self.outcome))
        if not 0.0 <= float(self.completion_ratio) <= 1.0:
            raise InputError("completion_ratio", "a ratio in [0, 1]", repr(self.completion_ratio))
        if (self.outcome is Outcome.SUCCESS) != (self.success_time_s is not None):
            raise InputError("success_time_s", "a time exactly when the outcome is success",
                             f"{self.success_time_s!r} with outcome {self.outcome.value}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dictionary (outcome as its string value)."""
        d = dataclasses.asdict(self)
        d["outcome"] = self.outcome.value
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrialResult":
        """Inverse of :meth:`to_dict` (unknown keys are ignored, e.g. extra diagnostics)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def evaluate_trial(object: str, seed: int, *, max_arc_reached_m: float, final_arc_m: float, length_m: float,
                   holding_at_end: bool, collision: bool, lost_at_arc_m: float | None, duration_s: float,
                   reason: str = "", final_fraction: float = 0.05,
                   completed_at_s: float | None = None) -> TrialResult:
    """Classify a trial and compute its metrics in one go (arguments as :func:`classify_outcome`).

    Args:
        duration_s: time from the start of the trial to its end in [s].
        completed_at_s: when the task was complete [s] (the stop decision), if the trial went
            on recording after it; the success time is this, else ``duration_s``.
    """
    outcome = classify_outcome(max_arc_reached_m, final_arc_m, length_m, holding_at_end, collision,
                               lost_at_arc_m, final_fraction)
    duration = _finite("duration_s", duration_s, 0.0)
    done = duration if completed_at_s is None else min(_finite("completed_at_s", completed_at_s, 0.0), duration)
    return TrialResult(object=object, seed=int(seed), outcome=outcome,
                       completion_ratio=completion_ratio(final_arc_m, length_m, lost_at_arc_m),
                       success_time_s=done if outcome is Outcome.SUCCESS else None,
                       duration_s=duration, reason=reason)


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` of a binomial proportion ``k / n``.

    ``centre = (p + z²/2n) / (1 + z²/n)``, ``half = z sqrt(p(1-p)/n + z²/4n²) / (1 + z²/n)``;
    ``n = 0`` gives the uninformative ``(0, 1)``.

    Args:
        k: successes, ``0 <= k <= n``.
        n: trials, ``n >= 0``.
        z: normal quantile (1.96 for 95 %).

    Raises:
        InputError: ``k`` or ``n`` out of range.
    """
    if int(n) != n or n < 0:
        raise InputError("n", "a non-negative integer", repr(n))
    if int(k) != k or not 0 <= k <= n:
        raise InputError("k", f"an integer in [0, n={n}]", repr(k))
    if n == 0:
        return 0.0, 1.0
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _group_summary(trials: Sequence[TrialResult]) -> dict[str, Any]:
    n = len(trials)
    counts = {o.value: sum(t.outcome is o for t in trials) for o in OUTCOMES}
    k = counts[Outcome.SUCCESS.value]
    lo, hi = wilson_interval(k, n)
    times = np.array([t.success_time_s for t in trials if t.success_time_s is not None], dtype=float)
    ratios = np.array([t.completion_ratio for t in trials], dtype=float)
    return {
        "n": n,
        "counts": counts,
        "success_rate": k / n if n else None,
        "success_interval": [lo, hi],
        "success_time_mean_s": float(times.mean()) if times.size else None,
        "success_time_sd_s": float(times.std(ddof=1)) if times.size > 1 else (0.0 if times.size else None),
        "completion_ratio_mean": float(ratios.mean()) if n else None,
        "completion_ratio_sd": float(ratios.std(ddof=1)) if n > 1 else (0.0 if n else None),
    }


def group_members() -> dict[str, tuple[str, ...]]:
    """``{"seen": presets, "unseen": presets}``: the pooled rows of :func:`outcome_table`."""
    from vitac.runtime.sim.objects import SEEN_OBJECTS, UNSEEN_OBJECTS

    return {"seen": SEEN_OBJECTS, "unseen": UNSEEN_OBJECTS}


def _seen_groups(trials: Sequence[TrialResult]) -> dict[str, list[TrialResult]]:
    """The trials pooled into ``seen`` and ``unseen`` presets, when both are present.

    The paper reports its generalisation claim per group (section IV-E: seen 80 %, unseen
    65 %), so a table over both gets a row for each. Objects that are not presets (a
    custom name in a test or a real-robot report) belong to neither; with only one group
    present its row would repeat the overall one, and none is made.
    """
    pooled = {name: [t for t in trials if t.object in members] for name, members in group_members().items()}
    return pooled if all(pooled.values()) else {}


def outcome_table(results: Iterable[TrialResult | Mapping[str, Any]]) -> dict[str, Any]:
    """Per-object, seen/unseen and overall summary of trials, JSON-friendly.

    Returns:
        ``{"objects": {name: summary}, "groups": {"seen": summary, "unseen": summary},
        "overall": summary}``, objects in first-seen order; ``groups`` is empty unless the
        trials hold both seen and unseen presets (:func:`_seen_groups`). A summary holds
        ``n``, ``counts`` (outcome value -> count), ``success_rate``, ``success_interval``
        (Wilson 95 %), ``success_time_mean_s``/``_sd_s`` (successes only),
        ``completion_ratio_mean``/``_sd``.
    """
    trials = [r if isinstance(r, TrialResult) else TrialResult.from_dict(r) for r in results]
    groups: dict[str, list[TrialResult]] = {}
    for t in trials:
        groups.setdefault(t.object, []).append(t)
    return {"objects": {name: _group_summary(g) for name, g in groups.items()},
            "groups": {name: _group_summary(g) for name, g in _seen_groups(trials).items()},
            "overall": _group_summary(trials)}


def _row(name: str, s: Mapping[str, Any]) -> str:
    n = s["n"]
    if n:
        lo, hi = s["success_interval"]
        rate = f"{100 * s['success_rate']:5.1f}% [{100 * lo:4.1f}, {100 * hi:5.1f}]"
    else:
        rate = "     -"
    cells = [f"{s['counts'][o.value]}/{n}" for o in OUTCOMES[1:]]
    t = s["success_time_mean_s"]
    time_s = f"{t:5.1f} ± {s['success_time_sd_s']:4.1f}" if t is not None else "     -"
    cr = s["completion_ratio_mean"]
    cr_s = f"{cr:.3f}" if cr is not None else "-"
    return (f"{name:<10} {rate:<22} " + " ".join(f"{c:>9}" for c in cells)
            + f"  {time_s:>12}  {cr_s:>6}")


def format_outcome_table(table: Mapping[str, Any]) -> str:
    """The paper's outcome table (Tab. 1-3 layout) as text, from :func:`outcome_table`'s result."""
    head = (f"{'object':<10} {'success (Wilson 95%)':<22} " + " ".join(f"{h:>9}" for h in
            ("collision", "early", "over", "dropping")) + f"  {'success t [s]':>12}  {'compl.':>6}")
    lines = [head, "-" * len(head)]
    lines += [_row(name, s) for name, s in table["objects"].items()]
    pooled = table.get("groups") or {}
    if pooled:
        lines += ["-" * len(head)] + [_row(name, s) for name, s in pooled.items()]
    if len(table["objects"]) > 1:
        lines += ["-" * len(head), _row("overall", table["overall"])]
    return "\n".join(lines)
