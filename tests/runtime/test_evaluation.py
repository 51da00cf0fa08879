"""Closed-loop evaluation: seeds, the per-object/overall table, parallel == serial, JSON, plot, clear errors."""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from vitac.cli import main
from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError, InputError, ModelError
from vitac.runtime.evaluation import config as eval_config
from vitac.runtime.evaluation import run as eval_run
from vitac.runtime.evaluation.config import BundledModelMissing, EvalConfig
from vitac.runtime.evaluation.outcome import OUTCOMES, TrialResult, wilson_interval
from vitac.runtime.evaluation.run import run_evaluation
from vitac.runtime.evaluation.seeds import EVAL_SEED_SALT, trial_seed, trial_seeds
from vitac.runtime.evaluation.table import evaluation_table
from vitac.runtime.sim.seeds import episode_seed

IMAGE = 64
#: Two objects x two trials of the scripted expert: the shared evaluation of this module.
EXPERT = {"objects": ("cable", "towel"), "trials": 2, "seed": 3, "policy": "expert", "image_size": IMAGE}


@pytest.fixture(scope="module")
def serial():
    """The expert evaluation of EXPERT, in this process."""
    return run_evaluation(EvalConfig(**EXPERT), progress=False)


def test_trial_seeds_are_stable_salted_and_independent_of_the_plan():
    """A trial's seed depends on (seed, object, index) only and never equals a collection seed."""
    assert trial_seed(0, "cable", 3) == trial_seed(0, "cable", 3)
    assert trial_seed(0, "cable", 3) != trial_seed(1, "cable", 3) != trial_seed(0, "towel", 3)
    short = trial_seeds(0, ["cable"], 5)
    long = trial_seeds(0, ["shoelace", "cable"], 10)
    assert short == [t for t in long if t[0] == "cable"][:5]
    words = np.random.SeedSequence([0, 1, 2, EVAL_SEED_SALT]).generate_state(1)[0]
    assert trial_seed(0, "cable", 2) == int(words)  # the documented scheme (cable is object 1)
    collection = {episode_seed(s, o, i) for s in range(3) for o in ("shoelace", "cable", "towel", "cloth")
                  for i in range(50)}
    assert not collection & {trial_seed(s, o, i) for s in range(3) for o in ("shoelace", "cable", "towel", "cloth")
                             for i in range(50)}


def test_trial_seeds_refuse_bad_plans():
    """Negative seeds, zero trials and unknown objects are refused with the field named."""
    with pytest.raises(InputError, match="seed"):
        trial_seed(-1, "cable", 0)
    with pytest.raises(InputError, match="trials"):
        trial_seeds(0, ["cable"], 0)
    with pytest.raises(ConfigError, match="objects"):
        build_config(EvalConfig, {"objects": "cable,spaghetti"})
    with pytest.raises(ConfigError, match="trials"):
        build_config(EvalConfig, {"trials": 0})


def test_expert_evaluation_table_has_objects_overall_and_wilson_intervals(serial):
    """The table holds every object and an overall entry; each class rate is a fraction with its Wilson interval."""
    table = serial.table()
    assert list(table["objects"]) == ["cable", "towel"]
    assert [t["index"] for t in serial.trials] == [0, 1, 0, 1]
    assert [t["seed"] for t in serial.trials] == [s for _, _, s in trial_seeds(3, ["cable", "towel"], 2)]
    for entry in [*table["objects"].values(), table["overall"]]:
        n = entry["n"]
        assert sum(entry["counts"].values()) == n
        for o in OUTCOMES:
            k = entry["counts"][o.value]
            assert entry[f"{o.value}_rate"] == pytest.approx(k / n)
            assert entry[f"{o.value}_interval"] == pytest.approx(list(wilson_interval(k, n)))
    assert table["overall"]["n"] == 4
    # the scripted expert traces these scenes to the end (sim ground truth)
    assert table["overall"]["counts"]["success"] == 4, serial.trials
    assert 0.95 <= table["overall"]["completion_ratio_mean"] <= 1.0
    assert table["overall"]["success_time_mean_s"] > 0


def test_parallel_workers_give_the_serial_results(serial):
    """Two worker processes produce exactly the serial trials, in the same order."""
    parallel = run_evaluation(EvalConfig(**EXPERT, workers=2), progress=False)
    assert parallel.trials == serial.trials


def test_table_from_trial_results_matches_the_outcome_counts():
    """evaluation_table counts classes per object and overall from TrialResult objects."""
    trials = [TrialResult("cable", 0, "success", 1.0, 5.0, 5.0), TrialResult("cable", 1, "object_dropping", 0.4, None, 3.0),
              TrialResult("cloth", 0, "over_tracing", 1.0, None, 7.0)]
    table = evaluation_table(trials)
    assert table["objects"]["cable"]["object_dropping_rate"] == 0.5
    assert table["overall"]["over_tracing_rate"] == pytest.approx(1 / 3)
    assert table["overall"]["success_interval"] == pytest.approx(list(wilson_interval(1, 3)))


def test_eval_cli_json_plot_and_out(tmp_path, capsys):
    """`vitac eval --json` prints one document with objects, overall and trials; --plot and --out write files."""
    plot, out = tmp_path / "eval.png", tmp_path / "eval.json"
    rc = main(["eval", "--policy", "expert", "--objects", "shoelace", "--trials", "2", "--image-size", str(IMAGE),
               "--json", "--no-progress", "--plot", str(plot), "--out", str(out)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= {"objects", "overall", "trials", "config"}
    assert list(doc["objects"]) == ["shoelace"] and doc["overall"]["n"] == 2 and len(doc["trials"]) == 2
    assert 0.0 <= doc["overall"]["success_rate"] <= 1.0
    assert json.loads(out.read_text())["overall"] == doc["overall"]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_cli_prints_the_paper_table_and_records_episodes(tmp_path, capsys):
    """Without --json the paper's table is printed; --episodes-dir keeps one named file per trial."""
    rc = main(["eval", "--policy", "expert", "--objects", "cable", "--trials", "1", "--image-size", str(IMAGE),
               "--no-progress", "--episodes-dir", str(tmp_path / "eps")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "success (Wilson 95%)" in text and "cable" in text
    files = sorted(p.name for p in (tmp_path / "eps").iterdir())
    assert files == [f"cable_000_s{trial_seed(0, 'cable', 0)}.hdf5"]


def test_missing_bundled_model_is_a_clear_error(tmp_path, monkeypatch, capsys):
    """Without --model and without the bundled policy the error names the file, --policy expert and make sim-model."""
    monkeypatch.setattr(eval_config, "default_model_path", lambda: tmp_path / "sim_policy.onnx")
    with pytest.raises(BundledModelMissing, match="sim_policy.onnx"):
        run_evaluation(EvalConfig(objects=("cable",), trials=1), progress=False)
    assert main(["eval", "--objects", "cable", "--trials", "1", "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "--policy expert" in err and "make sim-model" in err
    with pytest.raises(ModelError, match="does not exist"):
        run_evaluation(EvalConfig(objects=("cable",), trials=1, model=tmp_path / "nope.onnx"), progress=False)


def test_plot_without_matplotlib_says_pip_install(tmp_path, monkeypatch):
    """plot_outcomes raises PlotUnavailable naming `pip install matplotlib` when matplotlib is missing."""
    from vitac.runtime.evaluation.plot import PlotUnavailable, plot_outcomes

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    table = evaluation_table([TrialResult("cable", 0, "success", 1.0, 5.0, 5.0)])
    with pytest.raises(PlotUnavailable, match="pip install matplotlib"):
        plot_outcomes(table["objects"], tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory):
    """A random-init small policy at 64 px exported with the fast TorchScript exporter, centred on the start pose."""
    torch = pytest.importorskip("torch", reason="exporting the test model needs the [train] extra")

    from vitac.export.pipeline import ExportOptions, build_export, write_model
    from vitac.runtime.control import build_sim_controller
    from vitac.train.configuration import preset
    from vitac.train.model import ViTacACT
    from vitac.train.normalisation import NormalisationStats

    root = tmp_path_factory.mktemp("eval-onnx")
    probe = build_sim_controller("cable", policy="expert", episodes_dir=root / "probe", realtime=False,
                                 image_size=IMAGE)
    state = probe.plant.robot.read_state()
    start = np.concatenate([probe.kin.ee_pose(state.joint_positions), state.gripper])
    probe.close()
    torch.manual_seed(0)
    cfg = preset("small", {"policy.top_size": (IMAGE, IMAGE), "policy.tactile_size": (IMAGE, IMAGE)})
    rng = np.random.default_rng(0)
    states = [start + 1e-4 * rng.standard_normal((40, 16))]
    stats = NormalisationStats.from_arrays(states, states)
    extra = {"preprocessing": {c: cfg.preprocessing_for(c) for c in ("top", "tactile")},
             "train_config": cfg.model_dump(mode="json"), "dataset_fingerprint": None}
    art = build_export(ViTacACT(cfg.policy).eval(), cfg.policy, stats, extra,
                       ExportOptions(exporter="torchscript", verify=False, quiet=True))
    return write_model(art.model, root / "tiny.onnx")


def test_onnx_policy_trials_are_reproducible_at_the_models_input_size(tiny_onnx):
    """An ONNX trial renders at the model's input size and, with a modelled latency, repeats exactly."""
    cfg = EvalConfig(objects=("cable",), trials=1, model=tiny_onnx, max_duration_s=1.0, threads=1)
    a = run_evaluation(cfg, progress=False)
    b = run_evaluation(cfg, progress=False)
    assert a.trials == b.trials
    assert a.trials[0]["duration_s"] <= 1.0 + 0.5  # stopped by max_duration (or earlier by a fault)
    assert eval_run._image_size_for(eval_run._onnx_policy(tiny_onnx, 1), None) == IMAGE
    doc = a.to_dict()
    assert doc["model"]["path"] == str(tiny_onnx) and doc["model"]["chunk_size"] == 30


def test_expert_evaluation_runs_without_torch(torch_free):
    """`vitac eval --policy expert` runs in a process where torch and the other parts cannot import."""
    proc = torch_free("""
        import json
        from vitac.cli import main
        raise SystemExit(main(["eval", "--policy", "expert", "--objects", "cable", "--trials", "1",
                               "--image-size", "64", "--json", "--no-progress"]))
    """)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["overall"]["n"] == 1


def test_bad_controller_override_is_refused_before_any_trial(capsys):
    """`vitac eval --set` with an unknown ControllerConfig field exits 1 naming the field."""
    assert main(["eval", "--policy", "expert", "--objects", "cable", "--trials", "1", "--no-progress",
                 "--set", "completion_thresh=0.9"]) == 1
    assert "completion_thresh" in capsys.readouterr().err
