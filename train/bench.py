"""``vitac bench train``: training samples per second at batch 8, each speed-up measured alone, beside LeRobot's ACT.

One timed unit is one full optimiser step of the real training code
(:func:`vitac.train.trainer.optimiser_step`: uint8 images → float, ImageNet normalisation,
CVAE + policy forward, eq. 11 loss, backward, gradient clip, AdamW) on an in-memory batch
of 8 synthetic samples, fp32, all cores. The data path (the trainer's loader over decoded,
cached frames) is timed apart and added to the best step.

Variants, measured round-robin so the machine's drift hits all alike (``VARIANTS``):

- ``before``: the step as it was (channels-last, fused AdamW, eager, the CVAE encoder's
  last layer over all 62 tokens);
- ``eager``: the trainer's default now — the CVAE encoder's last layer computes only the
  CLS row it returns (exact: :meth:`vitac.train.transformer.EncoderLayer.forward`);
- ``eager_nchw`` / ``eager_foreach``: ``eager`` without channels-last convolutions / with the
  per-tensor (foreach) AdamW instead of the fused one, to show what each is worth;
- ``compiled``: ``eager`` under ``torch.compile`` (``TrainConfig.compile``); its one-off
  compile time is reported too (``--quick`` skips it).

``--config small`` (default): the paper's widths (d_model 512, ff 3200, 4+4 encoder
layers, 1 decoder layer, chunk 60, ResNet18 ×2) at two 96² images. ``--config paper``: the
same at 480². LeRobot's ACT on the same shapes is run live before and after our cases when
its environment is present (:mod:`vitac.train.bench_lerobot`); otherwise the figures
measured once on this machine (issue 4) are quoted and marked as such.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise
from vitac.train.bench_lerobot import LeRobotBaselineError, find_lerobot, run_lerobot_act
from vitac.train.configuration import TrainConfig, preset
from vitac.train.model import ViTacACT
from vitac.train.trainer import build_optimizer, optimiser_step

__all__ = ["run", "VARIANTS"]

BATCH = 8
#: LeRobot ACT training samples/s, batch 8, two images, state/action 16, chunk 60 (issue 4).
LEROBOT_QUOTED = {480: 0.37, 96: 3.8}
QUOTED_SOURCE = "quoted: measured once on this machine in issue 4 (no LeRobot environment found now)"

#: name -> (channels_last, fused_optimizer, compile, CLS-only CVAE last layer).
VARIANTS: dict[str, tuple[bool, bool, bool, bool]] = {
    "before": (True, True, False, False),
    "eager": (True, True, False, True),
    "eager_nchw": (False, True, False, True),
    "eager_foreach": (True, False, False, True),
    "compiled": (True, True, True, True),
}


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


def _full_last_layer(encoder: torch.nn.Module) -> None:
    """Make ``encoder`` compute every row of its last layer again (the ``before`` variant)."""
    forward = encoder.forward

    def full(x, pos, key_keep=None, n_out=None):  # noqa: ANN001, ANN202
        out = forward(x, pos, key_keep)
        return out if n_out is None else out[:, :n_out]

    encoder.forward = full


class _Case:
    """One variant's model, optimiser and config, ready to step."""

    def __init__(self, config: TrainConfig, variant: tuple[bool, bool, bool, bool]):
        channels_last, fused, compiled, cls_only = variant
        self.config = config.model_copy(update={"precision": "fp32", "batch_size": BATCH, "compile": compiled,
                                                "channels_last": channels_last, "fused_optimizer": fused})
        torch.manual_seed(0)
        self.model = ViTacACT(self.config.policy)
        if channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        if not cls_only and self.config.policy.use_vae:
            _full_last_layer(self.model.vae_encoder)
        self.optimizer, self.scheduler = build_optimizer(self.model, self.config)
        self.net = torch.compile(self.model) if compiled else self.model
        self.device = torch.device("cpu")

    def step(self, batch: dict[str, torch.Tensor]) -> float:
        """One optimiser step; its wall time [s]."""
        t0 = time.perf_counter()
        optimiser_step(self.net, self.optimizer, self.scheduler, batch, self.config, self.device, None)
        return time.perf_counter() - t0


def _measure(config: TrainConfig, repeats: int, warmup: int) -> list[float]:
    """Samples/s of each of ``repeats`` timed optimiser steps of the trainer's default step."""
    case = _Case(config, (config.channels_last, config.fused_optimizer, config.compile, True))
    batches = [_batch(config, torch.Generator().manual_seed(s)) for s in range(2)]
    for i in range(warmup):
        case.step(batches[i % 2])
    return [BATCH / case.step(batches[i % 2]) for i in range(repeats)]


def _data_path_s(config: TrainConfig, batches: int) -> float:
    """Median wall time of one batch from the trainer's loader over cached frames [s]."""
    from vitac.train.dataset import ChunkDataset, EpisodeArrays
    from vitac.train.normalisation import NormalisationStats

    p, rng = config.policy, np.random.default_rng(0)
    (tw, th), (cw, ch) = p.top_size, p.tactile_size
    episodes = [EpisodeArrays(path=f"synthetic-{i}", state=rng.normal(size=(200, 16)).astype(np.float32),
                              action=rng.normal(size=(200, 16)).astype(np.float32),
                              centre_weight=rng.random(200, dtype=np.float32),
                              completion=np.linspace(0, 1, 200, dtype=np.float32),
                              images={"top": rng.integers(0, 256, (200, th, tw, 3), dtype=np.uint8),
                                      "tactile": rng.integers(0, 256, (200, ch, cw, 3), dtype=np.uint8)})
                for i in range(4)]
    stats = NormalisationStats.from_arrays([e.state for e in episodes], [e.action for e in episodes])
    prep = {cam: config.preprocessing_for(cam) for cam in ("top", "tactile")}
    data = ChunkDataset(episodes, stats, p.chunk_size, prep, p.cameras, samples_per_episode=BATCH * batches)
    loader = torch.utils.data.DataLoader(data, batch_size=BATCH, shuffle=True, num_workers=0)
    times, t0 = [], time.perf_counter()
    for _ in loader:
        times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
    return float(np.median(times))


def _step_gflop(case: _Case, batch: dict[str, torch.Tensor]) -> float:
    """FLOPs of one optimiser step of ``case`` [GFLOP] (``torch.utils.flop_counter``: matmuls, convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        case.step(batch)
    return counter.get_total_flops() / 1e9


def _gemm_rate(config: TrainConfig, repeats: int = 10) -> float:
    """The best fp32 GEMM rate this machine reaches on the transformer's shapes [GFLOP/s].

    Shapes: the CVAE encoder's feed-forward (62·B rows × d_model × ff, both ways) and a
    d_model² projection; with the step's FLOP count it gives the compute floor of a step.
    """
    p = config.policy
    rows = (p.chunk_size + 2) * BATCH
    best = 0.0
    for m, k, n in ((rows, p.d_model, p.dim_feedforward), (rows, p.dim_feedforward, p.d_model),
                    (p.dim_feedforward, rows, p.d_model), (rows, p.d_model, p.d_model)):
        a, b = torch.randn(m, k), torch.randn(k, n)
        for _ in range(2):
            a @ b
        t0 = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = max(best, 2 * m * k * n * repeats / (time.perf_counter() - t0) / 1e9)
    return best


def _lerobot(report: BenchReport, size: int, repeats: int, when: str, env) -> float | None:  # noqa: ANN001
    try:
        r = run_lerobot_act(env, size, BATCH, repeats)
    except LeRobotBaselineError as exc:
        report.config[f"lerobot_{when}"] = str(exc)
        return None
    report.baselines.append({**r, "name": f"lerobot_act_{size}_{when}", "unit": "samples/s",
                             "source": f"LeRobot's ACT run live {when} our cases (torch {r.get('torch')})"})
    return float(r["median"])


def run(options: BenchOptions) -> BenchReport:
    size = 480 if options.config == "paper" else 96
    repeats, warmup = options.n(5 if size == 480 else 10, 2), 1 if options.quick else 2
    names = [n for n in VARIANTS if not (options.quick and VARIANTS[n][2])]
    report = BenchReport(bench="train", config={"config": options.config or "small", "image": size, "batch": BATCH,
                                                "precision": "fp32", "threads": torch.get_num_threads(),
                                                "variants": names})
    paper = preset("paper")
    cfg = paper.model_copy(update={"policy": paper.policy.model_copy(
        update={"top_size": (size, size), "tactile_size": (size, size)})})
    report.config["policy"] = _policy_summary(cfg)
    env, why = (None, "skipped under --quick") if options.quick else find_lerobot()
    report.config["lerobot_environment"] = str(env.python) if env else why
    lerobot = [_lerobot(report, size, repeats, "before", env)] if env else []

    cases, batches = {}, [_batch(cfg, torch.Generator().manual_seed(s)) for s in range(2)]
    for name in names:
        cases[name] = _Case(cfg, VARIANTS[name])
        t0 = time.perf_counter()
        for i in range(warmup):
            cases[name].step(batches[i % 2])
        report.results.append(figure(f"{name}_warmup", time.perf_counter() - t0, "s", steps=warmup))
    rates: dict[str, list[float]] = {n: [] for n in names}
    for i in range(repeats):  # round-robin: drift shared by all variants
        for name, case in cases.items():
            rates[name].append(BATCH / case.step(batches[i % 2]))
    for name in names:
        report.results.append(summarise(f"{name}_{size}", rates[name], "samples/s", batch=BATCH))
    medians = {n: float(np.median(rates[n])) for n in names}
    for name in names:
        if name != "before":
            report.results.append(figure(f"{name}_vs_before", medians[name] / medians["before"], "x"))
    best = max(medians, key=medians.get)
    flops = {n: _step_gflop(cases[n], batches[0]) for n in ("before", "eager") if n in cases}
    for n, g in flops.items():
        report.results.append(figure(f"{n}_step_flop", g, "GFLOP"))
    peak = _gemm_rate(cfg)
    report.results.append(figure("gemm_peak_fp32", peak, "GFLOP/s", note="best of the model's GEMM shapes"))
    if "eager" in flops:  # every FLOP at the best GEMM rate: what no implementation of this step beats
        report.results.append(figure("compute_floor_eager", BATCH * peak / flops["eager"], "samples/s"))
    load_s = _data_path_s(cfg, 4 if options.quick else 16)
    report.results.append(figure("data_path_per_batch", load_s * 1e3, "ms", batch=BATCH))
    with_data = BATCH / (BATCH / medians[best] + load_s)
    report.results.append(figure(f"{best}_{size}_with_data_path", with_data, "samples/s"))
    del cases

    if env:
        lerobot.append(_lerobot(report, size, repeats, "after", env))
    measured = [x for x in lerobot if x is not None]
    if measured:
        base, source = float(np.mean(measured)), "mean of the live LeRobot runs around ours"
    else:
        base, source = LEROBOT_QUOTED[size], QUOTED_SOURCE
        report.baselines.append(figure(f"lerobot_act_{size}", base, "samples/s", source=QUOTED_SOURCE))
    report.config["lerobot_ratio_basis"] = source
    for name in names:
        report.results.append(figure(f"{name}_vs_lerobot", medians[name] / base, "x"))
    report.results.append(figure(f"{best}_with_data_path_vs_lerobot", with_data / base, "x"))
    return report


def _policy_summary(config: TrainConfig) -> dict[str, Any]:
    p = config.policy
    return {"image": list(p.top_size), "chunk": p.chunk_size, "d_model": p.d_model, "ff": p.dim_feedforward,
            "enc": p.n_encoder_layers, "vae_enc": p.n_vae_encoder_layers, "dec": p.n_decoder_layers,
            "backbone_width": p.backbone_width}
