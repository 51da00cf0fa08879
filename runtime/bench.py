"""The benchmark harness: timing statistics, machine facts, and the JSON report format.

Every ``vitac bench`` module returns a :class:`BenchReport`; ``--json`` prints
``report.to_dict()`` (DESIGN.md "Benchmarks and machine-readable output"). Warm up before
timing; report medians and tails, never a single run. Tests never assert on these numbers.
"""
from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


@dataclasses.dataclass
class BenchOptions:
    """Options common to every bench (``vitac bench NAME --config ... --quick``).

    Attributes:
        config: model size preset (``paper`` / ``small``) for benches that time a model.
        quick: fewer repeats (a smoke run).
        repeats: timed repeats, overriding the bench's own count.
        model: ONNX file for benches that run one.
        random_model: ``model`` is a random-weight ``config``-size model the bench dispatcher
            built (:mod:`vitac.bench_models`), not the user's.
    """

    config: str | None = None
    quick: bool = False
    repeats: int | None = None
    model: str | None = None
    random_model: bool = False

    def n(self, default: int, quick: int) -> int:
        """Number of timed repeats: ``--repeats`` if given, else ``quick`` or ``default``."""
        if self.repeats is not None:
            return max(1, self.repeats)
        return quick if self.quick else default


def machine_info() -> dict[str, Any]:
    """Facts about this machine that a reader needs to compare figures."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "numpy": np.__version__}


def summarise(name: str, samples: Sequence[float], unit: str, **extra: Any) -> dict[str, Any]:
    """One result entry: median, p90, p99, min, max and n of ``samples`` (already in ``unit``)."""
    a = np.asarray(samples, dtype=float)
    if a.size == 0:
        raise ValueError(f"bench result {name!r} has no samples")
    out = {"name": name, "unit": unit, "median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
           "p99": float(np.percentile(a, 99)), "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}
    out.update(extra)
    return out


def figure(name: str, value: float, unit: str, **extra: Any) -> dict[str, Any]:
    """A single-valued result (a rate, a ratio with unit ``"x"``, a count)."""
    return {"name": name, "unit": unit, "median": float(value), "n": 1, **extra}


def time_calls(fn: Callable[[], Any], repeats: int, warmup: int = 3) -> list[float]:
    """Wall time of ``repeats`` calls of ``fn`` in [ms], after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


@dataclasses.dataclass
class BenchReport:
    """A bench's figures: ``results`` (ours, ratios too) and ``baselines`` (what we compare to)."""

    bench: str
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    results: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    baselines: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    machine: dict[str, Any] = dataclasses.field(default_factory=machine_info)

    def to_dict(self) -> dict[str, Any]:
        return {"bench": self.bench, "machine": self.machine, "config": self.config,
                "results": self.results, "baselines": self.baselines}

    def to_table(self) -> str:
        """Human-readable table of results and baselines."""
        lines = [f"== bench {self.bench} ==  ({self.machine.get('cpu')}, {self.machine.get('cores')} cores)"]
        if self.config:
            lines.append("config: " + ", ".join(f"{k}={v}" for k, v in self.config.items()))
        rows = [("result", r) for r in self.results] + [("baseline", b) for b in self.baselines]
        for kind, r in rows:
            tail = "".join(f"  {k} {r[k]:.4g}" for k in ("p90", "p99", "max") if isinstance(r.get(k), (int, float)))
            src = f"  [{r['source']}]" if "source" in r else ""
            lines.append(f"  {kind:<8} {r['name']:<36} {r['median']:>10.4g} {r['unit']:<10}{tail}  n={r.get('n', 1)}{src}")
        return "\n".join(lines)
