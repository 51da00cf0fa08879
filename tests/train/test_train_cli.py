"""`vitac train` end to end on tiny data: presets + overrides, ablations, resume, curves, clear errors."""
from __future__ import annotations

from vitac.cli import main
from vitac.train.checkpoint import load_checkpoint

from train_fixtures import synthetic_data  # noqa: F401 - fixture

TINY = ["policy.top_size=[32, 32]", "policy.tactile_size=[32, 32]", "policy.chunk_size=8", "policy.d_model=32",
        "policy.n_heads=2", "policy.dim_feedforward=64", "policy.n_encoder_layers=1",
        "policy.n_vae_encoder_layers=1", "policy.latent_dim=8", "policy.backbone_width=8", "num_threads=1"]


def _args(data, out, *extra):
    args = ["train", "--data", str(data), "--out", str(out), "--no-progress", *extra]
    for item in TINY:
        args += ["--set", item]
    return args


def test_cli_trains_resumes_and_plots(synthetic_data, tmp_path, capsys):
    """A 1-epoch run, resumed to 2 epochs with --plot, leaves checkpoints and curves.png."""
    out = tmp_path / "run"
    assert main(_args(synthetic_data, out, "--config", "small", "--epochs", "1")) == 0
    assert "trained 1 epochs" in capsys.readouterr().out
    assert main(["train", "--data", str(synthetic_data), "--out", str(out), "--resume", "--epochs", "2", "--plot",
                 "--no-progress"]) == 0
    assert "trained 2 epochs" in capsys.readouterr().out
    _, policy, _, extra = load_checkpoint(out / "checkpoints" / "last")
    assert extra["epoch"] == 2 and policy.d_model == 32
    assert (out / "curves.png").stat().st_size > 1000


def test_cli_ablations_reach_the_checkpoint(synthetic_data, tmp_path):
    """--ablation no_tactile --ablation no_task_loss --ablation joint_space shape the saved policy."""
    out = tmp_path / "abl"
    assert main(_args(synthetic_data, out, "--config", "small", "--epochs", "1", "--ablation", "no_tactile",
                      "--ablation", "no_task_loss", "--ablation", "joint_space")) == 0
    model, policy, stats, extra = load_checkpoint(out / "checkpoints" / "last")
    assert policy.cameras == ("top",) and model.completion_head is None
    assert policy.state_space == "joint" and stats.state_space == "joint"
    assert extra["state_names"][0] == "yumi_joint_1_l"


def test_cli_errors_name_the_problem(synthetic_data, tmp_path, capsys):
    """An unknown --set key and an empty data directory fail with exit 1 and a clear message."""
    assert main(_args(synthetic_data, tmp_path / "x", "--config", "small", "--set", "policy.bogus=1")) == 1
    assert "policy.bogus" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(_args(tmp_path / "empty", tmp_path / "y", "--config", "small")) == 1
    assert "no episode files" in capsys.readouterr().err
