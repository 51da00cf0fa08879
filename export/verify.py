"""Check an exported graph against PyTorch: error table, bounds, and a loud failure past them.

Errors are measured on *normalised* actions (``(a - action_mean) / action_std``, so 0.01 is
1 % of an element's spread in the training data, whatever its unit) and on completion
(already in [0, 1]). For each input source (frames from episode files, random inputs):

- ``max_abs`` = ``max |onnx - torch|``;
- ``max_rel`` = ``max |onnx - torch| / max |torch|`` (norm-wise, so it stays meaningful
  where single elements pass through zero);
- ``mean_abs`` = ``mean |onnx - torch|``.

Bounds per precision (:data:`TOLERANCES`): fp32 must match to ``1e-4`` absolute (issue 5);
fp16 to the half-precision bounds below; int8 is bounded on its *mean* error on episode
frames (``<= 0.02``, i.e. 2 % of the action std, and ``<= 0.02`` on completion), because
random noise images are far outside the calibration distribution (reported, not bounded).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from vitac.runtime.errors import ModelError

__all__ = ["Tolerance", "TOLERANCES", "VerificationError", "Sample", "ErrorRow", "VerificationReport",
           "compare_outputs", "verify_session"]


@dataclasses.dataclass(frozen=True)
class Tolerance:
    """The bounds one precision must meet (None = reported only).

    Attributes:
        actions_max_abs: bound on ``max_abs`` of normalised actions.
        completion_max_abs: bound on ``max_abs`` of completion.
        actions_mean_abs: bound on ``mean_abs`` of normalised actions.
        completion_mean_abs: bound on ``mean_abs`` of completion.
        sources: the input sources the bounds apply to.
    """

    actions_max_abs: float | None = None
    completion_max_abs: float | None = None
    actions_mean_abs: float | None = None
    completion_mean_abs: float | None = None
    sources: tuple[str, ...] = ("episodes", "random")


TOLERANCES: dict[str, Tolerance] = {
    "fp32": Tolerance(actions_max_abs=1e-4, completion_max_abs=1e-4),
    "fp16": Tolerance(actions_max_abs=5e-2, completion_max_abs=2e-2, actions_mean_abs=1e-2,
                      completion_mean_abs=5e-3),
    "int8": Tolerance(actions_mean_abs=0.02, completion_mean_abs=0.02, sources=("episodes",)),
}


class VerificationError(ModelError):
    """The exported graph disagrees with PyTorch past the tolerance.

    Attributes:
        report: the :class:`VerificationReport` (its ``table()`` is in the message).
    """

    def __init__(self, report: "VerificationReport"):
        self.report = report
        super().__init__(f"{report.precision} export differs from PyTorch past the tolerance:\n{report.table()}")


@dataclasses.dataclass
class Sample:
    """A batch of inputs: ``state`` float32 (B, 16) raw, ``top``/``tactile`` uint8 (B, H, W, 3)."""

    source: str
    state: np.ndarray
    top: np.ndarray
    tactile: np.ndarray


@dataclasses.dataclass
class ErrorRow:
    """One output's error on one source."""

    source: str
    output: str
    n: int
    max_abs: float
    max_rel: float
    mean_abs: float
    bound: str
    ok: bool


@dataclasses.dataclass
class VerificationReport:
    """All rows of one verification, and whether every bound held."""

    precision: str
    rows: list[ErrorRow]

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.rows)

    def table(self) -> str:
        """The error table (actions are normalised: ``(a - mean) / std``)."""
        lines = [f"{'source':<9} {'n':>4} {'output':<13} {'max_abs':>10} {'max_rel':>10} {'mean_abs':>10}  "
                 f"{'bound':<26} ok"]
        for r in self.rows:
            lines.append(f"{r.source:<9} {r.n:>4} {r.output:<13} {r.max_abs:>10.3g} {r.max_rel:>10.3g} "
                         f"{r.mean_abs:>10.3g}  {r.bound:<26} {'yes' if r.ok else 'NO'}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Nested form for the model metadata: ``{"ok", source: {"n", output: {stat: value}}}``."""
        out: dict[str, Any] = {"ok": self.ok}
        for r in self.rows:
            src = out.setdefault(r.source, {"n": r.n})
            key = "actions_norm" if r.output.startswith("actions") else "completion"
            src[key] = {stat: float(f"{getattr(r, stat):.4g}") for stat in ("max_abs", "max_rel", "mean_abs")}
            src[key]["bound"] = r.bound
        return out


def _row(source: str, output: str, got: np.ndarray, ref: np.ndarray, tol: Tolerance, precision: str) -> ErrorRow:
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    if got.shape != ref.shape:
        raise ModelError(f"{precision} verification: {output} shape {got.shape} differs from PyTorch {ref.shape}")
    finite = bool(np.all(np.isfinite(got)))
    diff = np.abs(got - ref) if finite else np.full(ref.shape, np.inf)
    max_abs, mean_abs = float(diff.max()), float(diff.mean())
    max_rel = max_abs / max(float(np.abs(ref).max()), 1e-12)
    key = "actions" if output.startswith("actions") else "completion"
    bounds, ok = [], finite
    if source in tol.sources:
        for stat, value in (("max_abs", max_abs), ("mean_abs", mean_abs)):
            limit = getattr(tol, f"{key}_{stat}")
            if limit is not None:
                bounds.append(f"{stat}<={limit:g}")
                ok = ok and value <= limit
    return ErrorRow(source, output, int(ref.shape[0]), max_abs, max_rel, mean_abs,
                    ", ".join(bounds) or "(reported)", ok)


def compare_outputs(precision: str, source: str, got: tuple[np.ndarray, np.ndarray],
                    ref: tuple[np.ndarray, np.ndarray], stats: dict[str, np.ndarray]) -> list[ErrorRow]:
    """Rows for one source: ``got``/``ref`` are raw ``(actions (B, k, 16), completion (B, k))``."""
    tol = TOLERANCES[precision]
    mean = np.asarray(stats["action_mean"], np.float64)
    std = np.asarray(stats["action_std"], np.float64)
    return [_row(source, "actions(norm)", (got[0] - mean) / std, (ref[0] - mean) / std, tol, precision),
            _row(source, "completion", got[1], ref[1], tol, precision)]


def verify_session(precision: str, run_onnx, run_torch, samples: Sequence[Sample],
                   stats: dict[str, np.ndarray], raise_on_failure: bool = True) -> VerificationReport:
    """Compare ``run_onnx`` against ``run_torch`` on every sample, grouped by source.

    Args:
        precision: ``fp32`` | ``fp16`` | ``int8`` (picks the bounds).
        run_onnx: ``(state, top, tactile) -> (actions, completion)`` numpy, raw units.
        run_torch: the same, the PyTorch reference.
        samples: the input batches.
        stats: the normalisation statistics (to normalise actions).
        raise_on_failure: raise :class:`VerificationError` when a bound fails.

    Raises:
        VerificationError: a bound fails (and ``raise_on_failure``).
    """
    by_source: dict[str, list[tuple]] = {}
    for s in samples:
        got = run_onnx(s.state, s.top, s.tactile)
        ref = run_torch(s.state, s.top, s.tactile)
        by_source.setdefault(s.source, []).append((got, ref))
    rows: list[ErrorRow] = []
    for source, pairs in by_source.items():
        got = tuple(np.concatenate([p[0][i] for p in pairs]) for i in range(2))
        ref = tuple(np.concatenate([p[1][i] for p in pairs]) for i in range(2))
        rows += compare_outputs(precision, source, got, ref, stats)
    report = VerificationReport(precision, rows)
    if raise_on_failure and not report.ok:
        raise VerificationError(report)
    return report
