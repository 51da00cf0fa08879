"""The train bench's timed unit runs the real optimiser step and reports in the bench format."""
from __future__ import annotations

from vitac.runtime.bench import BenchReport
from vitac.train import bench

from train_fixtures import tiny_config


def test_measure_returns_one_rate_per_repeat():
    """_measure gives `repeats` positive finite samples/s figures."""
    rates = bench._measure(tiny_config(), repeats=2, warmup=1)
    assert len(rates) == 2 and all(r > 0 for r in rates)


def test_case_reports_rates_and_ratio_against_the_baseline():
    """A case adds a samples/s result per precision and a ratio (unit x) against the LeRobot figure."""
    report = BenchReport(bench="train")
    bench._case("tiny", tiny_config(), repeats=1, warmup=0, baseline=3.8, report=report, threads=[1])
    units = {r["name"]: r["unit"] for r in report.results}
    assert any(u == "samples/s" for u in units.values())
    ratios = [r for r in report.results if r["unit"] == "x"]
    assert ratios and all(r["name"].endswith("_vs_lerobot") for r in ratios)
    doc = report.to_dict()
    assert set(doc) == {"bench", "machine", "config", "results", "baselines"}
