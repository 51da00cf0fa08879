"""``vitac bench train``: training samples per second at batch 8, against LeRobot's ACT on the same shapes.

One timed unit is one full optimiser step of the real training code
(:func:`vitac.train.trainer.optimiser_step`: uint8 images → float, jitter, ImageNet
normalisation, CVAE + policy forward under the configured autocast, eq. 11 loss,
backward, gradient clip, AdamW) on an in-memory batch of 8 synthetic samples; data
loading is not timed (the trainer caches decoded frames in memory).

- ``--config paper``: the paper model (d_model 512, ff 3200, 4+4 encoder layers, chunk 60,
  full-width ResNet18 ×2) at two 480² images — compared with LeRobot's ACT, 0.37 samples/s.
- ``--config small`` (default): the same paper-width model at two 96² images (LeRobot:
  3.8 samples/s), and our ``small`` preset at its own shapes.

Each figure is reported in the trainer's default precision (bf16 autocast where the CPU has
bf16 units) and in fp32, with all cores and with one thread (``_t2``/``_t1``). The LeRobot
figures were measured once on this machine (issue 4) and are quoted, not re-run here.
"""
from __future__ import annotations

import os
from typing import Any

import torch

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise
from vitac.train.configuration import TrainConfig, preset
from vitac.train.model import ViTacACT
from vitac.train.trainer import build_optimizer, optimiser_step, resolve_precision

__all__ = ["run"]

BATCH = 8
#: LeRobot ACT training samples/s, batch 8, two images, state/action 16, chunk 60 (issue 4).
LEROBOT_BASELINES = {480: 0.37, 96: 3.8}
SOURCE = "measured on this machine (issue 4): LeRobot ACT, batch 8, two images, state/action 16, chunk 60"


def _batch(config: TrainConfig, generator: torch.Generator) -> dict[str, torch.Tensor]:
    p = config.policy
    k = p.chunk_size
    (tw, th), (cw, ch) = p.top_size, p.tactile_size
    return {
        "state": torch.randn(BATCH, p.state_dim, generator=generator),
        "actions": torch.randn(BATCH, k, p.action_dim, generator=generator),
        "action_is_pad": torch.arange(k).expand(BATCH, k) >= torch.randint(k // 2, k + 1, (BATCH, 1),
                                                                           generator=generator),
        "centre_weight": torch.rand(BATCH, k, generator=generator) * 0.6 + 0.4,
        "completion": torch.rand(BATCH, k, generator=generator),
        "top": torch.randint(0, 256, (BATCH, th, tw, 3), dtype=torch.uint8, generator=generator),
        "tactile": torch.randint(0, 256, (BATCH, ch, cw, 3), dtype=torch.uint8, generator=generator),
    }


def _measure(config: TrainConfig, repeats: int, warmup: int) -> list[float]:
    """Samples/s of each of ``repeats`` timed optimiser steps."""
    import time

    torch.manual_seed(0)
    device = torch.device("cpu")
    amp = resolve_precision(config.precision, device)
    model = ViTacACT(config.policy)
    if config.channels_last:
        model = model.to(memory_format=torch.channels_last)
    optimizer, scheduler = build_optimizer(model, config)
    g = torch.Generator().manual_seed(0)
    batches = [_batch(config, g) for _ in range(2)]
    for i in range(warmup):
        optimiser_step(model, optimizer, scheduler, batches[i % 2], config, device, amp)
    out = []
    for i in range(repeats):
        t0 = time.perf_counter()
        optimiser_step(model, optimizer, scheduler, batches[i % 2], config, device, amp)
        out.append(BATCH / (time.perf_counter() - t0))
    return out


def _thread_counts() -> list[int]:
    cores = os.cpu_count() or 1
    return [cores, 1] if cores > 1 else [1]


def _case(name: str, config: TrainConfig, repeats: int, warmup: int, baseline: float | None,
          report: BenchReport, threads: list[int] | None = None) -> None:
    """Samples/s of ``config`` per precision (auto = bf16 where supported, and fp32) and thread count.

    Thread counts: all cores and 1 (``num_threads`` is a training setting; on a loaded
    machine one thread per process can beat oversubscribed OpenMP threads).
    """
    before = torch.get_num_threads()
    try:
        for n_threads in threads or _thread_counts():
            torch.set_num_threads(n_threads)
            for precision in ("auto", "fp32"):
                cfg = config.model_copy(update={"precision": precision, "batch_size": BATCH})
                dtype = resolve_precision(precision, torch.device("cpu"))
                label = f"{name}_{'bf16' if dtype is not None else 'fp32'}_t{n_threads}"
                if any(r["name"] == label for r in report.results):
                    continue  # auto already ran fp32
                rates = _measure(cfg, repeats, warmup)
                report.results.append(summarise(label, rates, "samples/s", batch=BATCH, threads=n_threads))
                if baseline is not None:
                    med = report.results[-1]["median"]
                    report.results.append(figure(f"{label}_vs_lerobot", med / baseline, "x"))
    finally:
        torch.set_num_threads(before)


def run(options: BenchOptions) -> BenchReport:
    which = options.config or "small"
    warmup = 1 if options.quick else 2
    report = BenchReport(bench="train", config={"config": which, "batch": BATCH, "threads": torch.get_num_threads()})
    paper = preset("paper")
    if which == "paper":
        repeats = options.n(5, 2)
        _case("paper_480", paper, repeats, warmup, LEROBOT_BASELINES[480], report)
        report.baselines.append(figure("lerobot_act_480", LEROBOT_BASELINES[480], "samples/s", source=SOURCE))
    else:
        repeats = options.n(10, 3)
        at96 = paper.model_copy(update={"policy": paper.policy.model_copy(
            update={"top_size": (96, 96), "tactile_size": (96, 96)})})
        _case("paper_widths_96", at96, repeats, warmup, LEROBOT_BASELINES[96], report)
        report.baselines.append(figure("lerobot_act_96", LEROBOT_BASELINES[96], "samples/s", source=SOURCE))
        small = preset("small")
        _case("small_preset", small, repeats, warmup, None, report)
        report.config["small_policy"] = _policy_summary(small)
    report.config["paper_policy"] = _policy_summary(paper)
    return report


def _policy_summary(config: TrainConfig) -> dict[str, Any]:
    p = config.policy
    return {"image": list(p.top_size), "chunk": p.chunk_size, "d_model": p.d_model, "ff": p.dim_feedforward,
            "enc": p.n_encoder_layers, "dec": p.n_decoder_layers, "backbone_width": p.backbone_width}
