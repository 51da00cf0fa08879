"""`vitac train` under torchrun: two CPU processes on the gloo backend train one model."""
from __future__ import annotations

import os
import subprocess
import sys

from vitac.train.checkpoint import load_checkpoint

from train_fixtures import synthetic_data  # noqa: F401 - fixture

TINY = ["policy.top_size=[32, 32]", "policy.tactile_size=[32, 32]", "policy.chunk_size=8", "policy.d_model=32",
        "policy.n_heads=2", "policy.dim_feedforward=64", "policy.n_encoder_layers=1",
        "policy.n_vae_encoder_layers=1", "policy.latent_dim=8", "policy.backbone_width=8",
        "data.samples_per_episode=2", "precision=fp32", "num_threads=1", "optim.warmup_steps=0"]


def test_two_process_gloo_run_keeps_replicas_in_sync(synthetic_data, tmp_path):
    """torchrun --nproc_per_node 2 runs the unchanged CLI; both ranks end with identical weights."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--standalone",
           "-m", "vitac", "train", "--data", str(synthetic_data), "--out", str(out), "--config", "small",
           "--epochs", "2", "--batch-size", "2", "--no-progress"]
    for item in TINY:
        cmd += ["--set", item]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    log = r.stdout + r.stderr
    assert "rank 0/2: DDP replicas in sync" in log and "rank 1/2: DDP replicas in sync" in log
    assert "world size 2" in log
    _, _, _, extra = load_checkpoint(out / "checkpoints" / "last")
    assert extra["epoch"] == 2
    # 3 training episodes x 2 starts = 6 samples per epoch, 3 per rank, full batches of 2 -> 1 step per epoch
    assert extra["step"] == 2
