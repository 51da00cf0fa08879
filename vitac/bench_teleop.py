"""``vitac bench teleop``: :mod:`vitac.runtime.benches.teleop` plus the display's image latency (server side).

``runtime`` may not import ``server``; this module joins the two reports.
"""
from __future__ import annotations

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise
from vitac.runtime.benches import teleop as runtime_teleop

__all__ = ["run"]


def run(options: BenchOptions) -> BenchReport:
    report = runtime_teleop.run(options)
    try:
        from vitac.server.bench_display import display_latency
    except ImportError as exc:  # the server extra is absent: the runtime figures stand
        report.results.append(figure("display_latency", float("nan"), "ms", error=f"not measured: {exc}"))
        return report
    try:
        d = display_latency(duration_s=5.0 if options.quick else 15.0)
    except Exception as exc:  # noqa: BLE001 - the other figures stand
        report.results.append(figure("display_latency", float("nan"), "ms", error=f"{type(exc).__name__}: {exc}"))
        return report
    if isinstance(d, dict):
        report.results.append(figure("display_latency", float(d.get("median_ms", float("nan"))), "ms",
                                     **{k: v for k, v in d.items() if k != "median_ms"}))
    else:
        report.results.append(summarise("display_latency", d, "ms"))
    return report
