"""The training loop: overfitting a few episodes, best/last checkpoints, TensorBoard scalars, resume."""
from __future__ import annotations

import json

import pytest
import torch

from vitac.train.checkpoint import CheckpointError, load_checkpoint
from vitac.train.trainer import Trainer

from train_fixtures import synthetic_data, tiny_config  # noqa: F401 - fixture

NO_JITTER = {"data.augment.brightness": 0.0, "data.augment.contrast": 0.0, "data.augment.gamma": 0.0}


def test_overfits_a_few_episodes(synthetic_data, tmp_path):
    """On 4 synthetic episodes the total loss and the centre (action) loss both fall at least 10x."""
    cfg = tiny_config(epochs=45, batch_size=8, **{"optim.lr": 1e-3, "optim.lr_backbone": 1e-3,
                                                  "optim.warmup_steps": 0, "data.samples_per_episode": 8,
                                                  "data.val_fraction": 0.0, **NO_JITTER})
    trainer = Trainer(cfg, synthetic_data, tmp_path / "run", progress=False)
    history = trainer.fit()
    trainer.close()
    first, last = history[0].train, history[-1].train
    assert first["total"] / last["total"] >= 10, (first, last)
    assert first["center"] / last["center"] >= 10, (first, last)
    assert last["task"] < first["task"]


def test_writes_best_last_history_and_every_scalar(synthetic_data, tmp_path):
    """A run leaves best/last checkpoints, config.json, history.jsonl and TensorBoard tags for every term."""
    out = tmp_path / "run"
    trainer = Trainer(tiny_config(epochs=2), synthetic_data, out, progress=False)
    trainer.fit()
    trainer.close()
    for name in ("best", "last"):
        assert (out / "checkpoints" / name / "model.safetensors").is_file()
    assert (out / "checkpoints" / "last" / "training_state.pt").is_file()
    assert json.loads((out / "config.json").read_text())["epochs"] == 2
    lines = (out / "history.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == [1, 2]
    _, _, _, extra = load_checkpoint(out / "checkpoints" / "best")
    assert extra["val_loss"] is not None and extra["backbone_init"] == "random"
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for split in ("train", "val"):
        for term in ("total", "center", "kl", "task", "l1"):
            assert f"{split}/{term}" in tags
    assert {"lr/head", "lr/backbone", "step/total"} <= tags


def test_best_checkpoint_has_the_lowest_validation_loss(synthetic_data, tmp_path):
    """best/ holds the epoch whose validation loss was lowest."""
    out = tmp_path / "run"
    trainer = Trainer(tiny_config(epochs=4), synthetic_data, out, progress=False)
    history = trainer.fit()
    trainer.close()
    best_epoch = min(history, key=lambda r: r.val["total"]).epoch
    _, _, _, extra = load_checkpoint(out / "checkpoints" / "best")
    assert extra["epoch"] == best_epoch


def test_resume_continues_where_it_stopped(synthetic_data, tmp_path):
    """Resuming a 2-epoch run to 3 epochs continues at epoch 2 with the saved weights and optimiser."""
    out = tmp_path / "run"
    cfg = tiny_config(epochs=2)
    t = Trainer(cfg, synthetic_data, out, progress=False)
    t.fit()
    weights = {k: v.clone() for k, v in t.model.state_dict().items()}
    steps = t.step
    t.close()
    cfg3 = tiny_config(epochs=3)
    r = Trainer(cfg3, synthetic_data, out, resume=True, progress=False)
    assert r.epoch == 2 and r.step == steps
    assert all(torch.equal(weights[k], v) for k, v in r.model.state_dict().items())
    assert len(r.optimizer.state) > 0
    history = r.fit()
    r.close()
    assert [h.epoch for h in history] == [1, 2, 3]


def test_resume_with_a_different_model_is_refused(synthetic_data, tmp_path):
    """Resuming with another policy config fails naming the differing key."""
    out = tmp_path / "run"
    t = Trainer(tiny_config(epochs=1), synthetic_data, out, progress=False)
    t.fit()
    t.close()
    with pytest.raises(CheckpointError, match="policy.d_model"):
        Trainer(tiny_config(epochs=2, **{"policy.d_model": 64}), synthetic_data, out, resume=True, progress=False)


def test_learning_rate_schedule_warms_up_then_decays_to_the_floor():
    """Linear warm-up to lr, then cosine to min_lr_ratio·lr at the last step; constant stays flat."""
    from vitac.train.model import ViTacACT
    from vitac.train.trainer import build_optimizer

    cfg = tiny_config(**{"optim.lr": 1.0, "optim.lr_backbone": 1.0, "optim.warmup_steps": 10,
                         "optim.schedule": "cosine", "optim.min_lr_ratio": 0.1})
    model = ViTacACT(cfg.policy)
    _, sched = build_optimizer(model, cfg, total_steps=110)
    f = sched.lr_lambdas[0]
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0)
    assert f(10) == pytest.approx(1.0) and f(60) == pytest.approx(0.55) and f(110) == pytest.approx(0.1)
    _, flat = build_optimizer(model, tiny_config(**{"optim.warmup_steps": 0, "optim.schedule": "constant"}), 100)
    assert flat.lr_lambdas[0](50) == 1.0


def test_same_seed_same_run(synthetic_data, tmp_path):
    """Two runs with one seed give identical loss histories; another seed differs."""
    def losses(seed, name):
        t = Trainer(tiny_config(epochs=2, seed=seed), synthetic_data, tmp_path / name, progress=False)
        h = t.fit()
        t.close()
        return [r.train["total"] for r in h]

    a, b, c = losses(0, "a"), losses(0, "b"), losses(1, "c")
    assert a == b and a != c


@pytest.mark.slow
def test_compiled_training_follows_eager_training_and_saves_plain_checkpoints(synthetic_data, tmp_path):
    """compile=True: the same losses as eager (inductor drawing its random numbers as eager does), and a
    checkpoint that loads into the plain, uncompiled network (no ``_orig_mod.`` prefixes)."""
    import torch._inductor.config as inductor_config

    def run(compiled: bool, name: str):
        cfg = tiny_config(epochs=2, compile=compiled, **NO_JITTER)
        t = Trainer(cfg, synthetic_data, tmp_path / name, progress=False)
        h = t.fit()
        t.close()
        return [x for r in h for x in (r.train["total"], r.val.get("total"))]

    torch._dynamo.reset()
    # torch's own scoped patch: monkeypatch's undo left the option missing from the config
    # module, and a later torch.export in the same process failed on it
    with inductor_config.patch(fallback_random=True):
        eager, compiled = run(False, "eager"), run(True, "compiled")
    torch._dynamo.reset()
    assert compiled == pytest.approx(eager, rel=1e-4)
    model, _, _, _ = load_checkpoint(tmp_path / "compiled" / "checkpoints" / "last")
    assert not any(k.startswith("_orig_mod") for k in model.state_dict())


def test_start_share_reaches_the_training_starts_only(synthetic_data, tmp_path):
    """data.start_share / start_window_s set the training set's start draw; validation stays uniform."""
    cfg = tiny_config(**{"data.start_share": 0.6, "data.start_window_s": 0.5})
    trainer = Trainer(cfg, synthetic_data, tmp_path / "run", progress=False)
    try:
        assert trainer.train_set.start_share == 0.6 and trainer.train_set._windows == [15] * len(trainer.train_episodes)
        assert trainer.val_set.start_share == 0.0
    finally:
        trainer.close()
