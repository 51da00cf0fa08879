"""``vitac bench teleop``: :mod:`vitac.runtime.benches.teleop` plus the display's image latency (server side).

``runtime`` may not import ``server``; this module joins the two reports.
"""
from __future__ import annotations

from vitac.runtime.bench import BenchOptions, BenchReport, figure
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
        doc = display_latency(seconds=3.0 if options.quick else 8.0)
    except Exception as exc:  # noqa: BLE001 - the other figures stand
        report.results.append(figure("display_latency", float("nan"), "ms", error=f"{type(exc).__name__}: {exc}"))
        return report
    for view, summ in (doc.get("client") or {}).items():
        if summ.get("median_ms") is None:
            continue
        report.results.append(figure(f"display_latency_{view}", summ["median_ms"], "ms", p90_ms=summ["p90_ms"],
                                     p99_ms=summ["p99_ms"], max_ms=summ["max_ms"], frames=summ["frames"],
                                     viewer="raw client on loopback"))
    return report
