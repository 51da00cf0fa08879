"""`vitac bench all`: every bench in turn at the ALL_OPTIONS sizes, a failing one reported without losing the rest."""
from __future__ import annotations

import json

from vitac import bench_cli
from vitac.cli import main
from vitac.runtime.bench import BenchOptions


def test_all_runs_each_bench_and_reports_one_that_cannot_run(monkeypatch, capsys):
    """A missing bench module becomes an error entry, the others still report, and the exit status is 1."""
    monkeypatch.setattr(bench_cli, "BENCHES", {"ik": "vitac.runtime.benches.ik",
                                               "api": "vitac.server.no_such_bench_module"})
    assert main(["bench", "all", "--json", "--quick"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["bench"] == "all" and [r["bench"] for r in doc["reports"]] == ["ik", "api"]
    assert doc["reports"][0]["results"] and doc["reports"][0]["wall_s"] >= 0
    assert "ModuleNotFoundError" in doc["reports"][1]["error"]


def test_all_uses_its_sizes_unless_the_command_line_sets_some():
    """options_for_all applies ALL_OPTIONS by default and leaves --quick/--repeats/--config runs alone."""
    assert set(bench_cli.ALL_OPTIONS) == set(bench_cli.BENCHES)
    assert bench_cli.options_for_all("inference", BenchOptions()).config == "paper"
    quick = BenchOptions(quick=True)
    assert bench_cli.options_for_all("inference", quick) is quick
    assert bench_cli.options_for_all("train", BenchOptions(config="paper")).config == "paper"
