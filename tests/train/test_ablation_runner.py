"""The Table I ablation runner: its plan (dry run), resumable execution, and the table/results/figure writer."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.evaluation.outcome import TrialResult, wilson_interval
from vitac.runtime.evaluation.table import evaluation_document
from vitac.train.ablation import (VARIANTS, AblationError, AblationPlan, Step, format_ablation_table, main,
                                  plan_ablation, run_plan, write_outputs)
from vitac.train.configuration import ABLATIONS


def test_dry_run_prints_one_collection_and_four_steps_per_variant_in_table_order(capsys, tmp_path):
    """--dry-run prints collect once, then train/export/eval per variant in Table I order with its switch."""
    assert main(["--dry-run", "--out", str(tmp_path), "--episodes", "3", "--epochs", "4", "--trials", "2",
                 "--image-size", "64"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 + 3 * 6
    assert lines[0].startswith("vitac sim collect") and "--episodes 3" in lines[0] and "--image-size 64" in lines[0]
    trains = [ln for ln in lines if ln.startswith("vitac train")]
    assert [ln.split("--out ")[1].split()[0].rsplit("/", 1)[1] for ln in trains] == list(VARIANTS)
    for ln, (v, switch) in zip(trains, VARIANTS.items()):
        assert ("--ablation " + switch in ln) if switch else "--ablation" not in ln
        assert "--epochs 4" in ln and f"--data {tmp_path}/data" in ln and "policy.top_size=[64, 64]" in ln
    evals = [ln for ln in lines if ln.startswith("vitac eval")]
    assert all("--trials 2 --seed 0" in ln for ln in evals)
    assert not list(tmp_path.iterdir())  # a dry run writes nothing


def test_mujoco_plan_collects_and_evaluates_on_that_engine(capsys, tmp_path):
    """--engine mujoco reaches the collection and every evaluation, with the set-aside and the
    evaluation's controller settings; the default plan stays on the geometric engine."""
    assert main(["--dry-run", "--out", str(tmp_path), "--engine", "mujoco", "--set-aside-failures",
                 "--eval-set", "min_tcp_height_m=0.021", "--eval-set", "completion_threshold=0.97",
                 "--variants", "no_tactile,ours"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "--engine mujoco" in lines[0] and lines[0].endswith("--set-aside-failures")
    evals = [ln for ln in lines if ln.startswith("vitac eval")]
    assert len(evals) == 2
    assert all("--engine mujoco" in ln and "--set min_tcp_height_m=0.021 --set completion_threshold=0.97" in ln
               for ln in evals)
    plan = plan_ablation(tmp_path, variants="ours")
    assert "--engine geometric" in plan.steps[0].shell() and "--set-aside-failures" not in plan.steps[0].shell()
    assert "--set " not in plan.steps[-1].shell() and plan.settings["engine"] == "geometric"


def test_plan_refuses_an_unknown_engine_and_a_setting_without_a_value(tmp_path):
    """An engine other than geometric/mujoco and an --eval-set without KEY=VALUE are InputErrors naming the option."""
    with pytest.raises(InputError, match="--engine"):
        plan_ablation(tmp_path, engine="bullet")
    with pytest.raises(InputError, match="--eval-set"):
        plan_ablation(tmp_path, eval_set=["min_tcp_height_m"])


def test_variants_are_the_training_ablation_switches():
    """Every non-'ours' variant names a switch of train/configuration.ABLATIONS, and all five are covered."""
    assert {s for s in VARIANTS.values() if s} == set(ABLATIONS)


def test_plan_refuses_unknown_variants_and_bad_counts(tmp_path):
    """Unknown variant names and non-positive counts are InputErrors naming the option."""
    with pytest.raises(InputError, match="--variants"):
        plan_ablation(tmp_path, variants="ours,no_smell")
    with pytest.raises(InputError, match="--trials"):
        plan_ablation(tmp_path, trials=0)
    plan = plan_ablation(tmp_path, variants="no_tactile,ours", trials=25)
    assert plan.variants == ("no_tactile", "ours") and "--trials 25" in plan.steps[-1].shell()


def test_run_plan_skips_finished_steps_and_names_a_failing_one(tmp_path):
    """A step whose output exists is skipped; a failing command raises AblationError with its command line."""
    done = tmp_path / "done.json"
    done.write_text("{}")
    plan = AblationPlan(tmp_path, (), (Step("skipped", ("report", "/definitely/not/here"), done),
                                       Step("eval:x", ("report", str(tmp_path / "missing")), tmp_path / "x.json")), {})
    logs: list[str] = []
    with pytest.raises(AblationError, match="eval:x failed with exit status 1: vitac report"):
        run_plan(plan, log=logs.append)
    assert "done already" in logs[0]


def test_an_evaluation_step_always_runs_and_resumes_from_its_document(tmp_path, capsys):
    """An evaluation step is never skipped for its output's presence: it runs `vitac eval --resume`,
    which runs only the trials the document lacks and checks the model and settings that made it;
    --force deletes the document first. Other steps are skipped when their output exists."""
    assert main(["--dry-run", "--out", str(tmp_path), "--trials", "3", "--objects", "cable,towel",
                 "--variants", "ours"]) == 0
    assert "--resume" in capsys.readouterr().out.splitlines()[-1]
    steps = {s.name: s for s in plan_ablation(tmp_path, variants="ours", objects="cable,towel", trials=3).steps}
    step = steps["eval:ours"]
    assert step.resumes and not steps["export:ours"].resumes
    step.output.parent.mkdir(parents=True)
    step.output.write_text(json.dumps({**_doc(2, 6), "complete": True}))
    assert not step.done()
    plan = AblationPlan(tmp_path, (), (Step("eval:x", ("report", str(tmp_path / "missing")), step.output, True),), {})
    with pytest.raises(AblationError):
        run_plan(plan, log=lambda m: None)
    assert step.output.exists()  # ran (and failed) without --force: the document stays
    with pytest.raises(AblationError):
        run_plan(plan, force=True, log=lambda m: None)
    assert not step.output.exists()


def _doc(successes: int, n: int = 8) -> dict:
    trials = [TrialResult("cable" if i % 2 else "towel", i, "success" if i < successes else "object_dropping",
                          1.0 if i < successes else 0.5, 6.0 + 0.1 * i if i < successes else None, 7.0)
              for i in range(n)]
    return evaluation_document([t.to_dict() for t in trials])


def test_outputs_hold_the_table_results_and_figure(tmp_path):
    """write_outputs writes table.md in Table I layout, results.json with every variant, and ablation.png."""
    results = {"no_tactile": _doc(3), "ours": _doc(6)}
    written = write_outputs(tmp_path, results, {"objects": "seen", "seed": 0, "config": "small"},
                            {"ours": ["vitac train ..."]}, {"train:ours": 1.0})
    table = Path(written["table"]).read_text()
    lo, hi = wilson_interval(6, 8)
    assert f"| **Ours** | 75.0% [{100 * lo:.1f}, {100 * hi:.1f}] | 0/8 | 0/8 | 0/8 | 2/8 |" in table
    assert "| w/o Tactile | 37.5%" in table
    assert "mechanism-level simulator" in table
    doc = json.loads(Path(written["results"]).read_text())
    assert list(doc["variants"]) == ["no_tactile", "ours"]
    assert doc["variants"]["ours"]["overall"]["counts"]["success"] == 6
    assert doc["variants"]["ours"]["commands"] == ["vitac train ..."]
    assert Path(written["plot"]).read_bytes()[:4] == b"\x89PNG"
    # the same 8 scenes: Ours traces 6 (0-5), w/o Tactile 3 (0-2): 3 only Ours', none only the variant's
    assert "| w/o Tactile | 8 | 3 | 3 | 0 | 2 | 0.25 |" in table
    assert doc["paired_with_ours"]["no_tactile"]["a_only"] == 3
    assert format_ablation_table(results).splitlines()[0].startswith("| Methods | Success rate (Wilson 95% CI)")
    assert "internal fault" not in table
    results["ours"]["trials"][7].update(state="fault", stop_reason="internal", reason="internal: InputError: depth_m")
    table = Path(write_outputs(tmp_path, results, plot=False)["table"]).read_text()
    assert "ended by an internal fault (counted by where the run stopped): Ours cable #? (internal: InputError" in table


def test_a_variant_evaluated_on_other_scenes_is_named_not_fatal(tmp_path):
    """A resumed run whose variant has other trials: the tables are written, that variant is not paired."""
    written = write_outputs(tmp_path, {"no_tactile": _doc(3, n=6), "no_vision": _doc(2), "ours": _doc(6)},
                            {"objects": "seen"}, plot=False)
    table = Path(written["table"]).read_text()
    assert "| w/o Vision | 8 | 2 | 4 | 0 | 2 |" in table
    assert "not paired with Ours: w/o Tactile: " in table and "8 vs 6 trials" in table
    assert set(json.loads(Path(written["results"]).read_text())["paired_with_ours"]) == {"no_vision"}


def test_a_mujoco_table_says_which_engine_it_comes_from(tmp_path):
    """The table's note names the MuJoCo physics engine when the settings say so."""
    written = write_outputs(tmp_path, {"ours": _doc(5)}, {"objects": "seen", "engine": "mujoco"}, plot=False)
    table = Path(written["table"]).read_text()
    assert "MuJoCo physics engine" in table and "mechanism-level" not in table and "mujoco engine." in table
