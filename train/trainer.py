"""The training loop: data, model, AdamW, validation, best/last checkpoints, resume, TensorBoard, DDP.

Build apart from run: :meth:`Trainer.__init__` loads and splits the data, computes the
normalisation statistics on the training split only, builds the model and optimiser (or
restores them with ``resume``) and logs what it built; :meth:`Trainer.fit` runs the epochs.

Per epoch: one pass of random chunk starts over the training episodes (ACT; several
per episode with ``data.samples_per_episode``), then validation on fixed starts of the
held-out episodes. ``best`` is the checkpoint with the lowest validation loss (the
paper's choice; the training loss when there is no validation split), ``last`` the most
recent (with the optimiser state for ``resume``); ``history.jsonl`` has one line per epoch
(:class:`EpochRecord`), :mod:`.curves` plots it. TensorBoard gets every loss term
(``train/…``, ``val/…``: total, center, kl, task, l1), the learning rates and throughput.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import random
import time
from pathlib import Path

import numpy as np
import torch

from vitac.runtime.errors import ConfigError
from vitac.train.augment import prepare_images
from vitac.train.checkpoint import (CheckpointError, config_differences, load_checkpoint, load_training_state,
                                    save_checkpoint)
from vitac.train.configuration import TrainConfig
from vitac.train.dataset import ChunkDataset, dataset_fingerprint, find_episodes, load_episode, split_episodes
from vitac.train.ddp import DistributedContext
from vitac.train.losses import LossTerms, policy_loss
from vitac.train.model import ViTacACT
from vitac.train.normalisation import NormalisationStats
from vitac.train.resnet import load_pretrained

__all__ = ["EpochRecord", "Trainer", "build_optimizer", "compute_loss", "optimiser_step", "resolve_device",
           "resolve_precision"]

log = logging.getLogger(__name__)

TERMS = ("total", "center", "kl", "task", "l1")


def _cpu_has_bf16() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def resolve_device(name: str) -> torch.device:
    """``auto`` → cuda when available, else cpu.

    Raises:
        ConfigError: ``cuda`` asked for but not available.
    """
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device", name, "CUDA is not available on this machine")
    return torch.device(name)


def resolve_precision(name: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype (None = fp32): ``auto`` is bf16 where the hardware has bf16 units."""
    if name == "fp32":
        return None
    if name == "bf16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else None
    return torch.bfloat16 if _cpu_has_bf16() else None


@dataclasses.dataclass
class EpochRecord:
    """Mean loss terms of one epoch (``val`` empty when not validated)."""

    epoch: int
    step: int
    train: dict[str, float]
    val: dict[str, float]
    seconds: float
    samples: int


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def compute_loss(net: torch.nn.Module, batch: dict[str, torch.Tensor], config: TrainConfig, device: torch.device,
                 amp_dtype: torch.dtype | None, train: bool) -> LossTerms:
    """Loss terms of one batch (images scaled, jittered when ``train``, ImageNet-normalised)."""
    augment = config.data.augment if train else None
    images = {}
    for cam in ("top", "tactile"):
        jitter = augment if (augment is not None and cam in augment.cameras) else None
        permute = augment.channel_permutation if (augment is not None and cam in augment.permute_cameras) else 0.0
        images[cam] = prepare_images(batch[cam], device, jitter, config.channels_last,
                                     channel_permutation=permute) \
            if cam in config.policy.cameras else batch[cam].to(device)
    state = batch["state"].to(device)
    actions = batch["actions"].to(device)
    pad = batch["action_is_pad"].to(device)
    with torch.autocast(device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
        prediction = net(state, images["top"], images["tactile"], actions=actions, action_is_pad=pad)
    return policy_loss(prediction, actions, pad, batch["centre_weight"].to(device), batch["completion"].to(device),
                       config.loss)


def optimiser_step(net: torch.nn.Module, optimizer: torch.optim.Optimizer, scheduler, batch: dict[str, torch.Tensor],
                   config: TrainConfig, device: torch.device, amp_dtype: torch.dtype | None) -> LossTerms:
    """Forward, backward, gradient-norm clip, AdamW and scheduler step on one batch."""
    net.train()
    terms = compute_loss(net, batch, config, device, amp_dtype, train=True)
    optimizer.zero_grad(set_to_none=True)
    terms.total.backward()
    if config.optim.grad_clip_norm > 0:
        torch.nn.utils.clip_grad_norm_(net.parameters(), config.optim.grad_clip_norm, foreach=True)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    return terms


def build_optimizer(model: ViTacACT, config: TrainConfig, total_steps: int = 0):  # noqa: ANN201 - (AdamW, LambdaLR)
    """AdamW with the backbone group at ``lr_backbone``; linear warm-up, then constant or cosine.

    Args:
        total_steps: optimiser steps of the whole run (for the cosine schedule).
    """
    o = config.optim
    groups = [{"params": model.head_parameters(), "lr": o.lr, "name": "head"}]
    if model.backbone_parameters():
        groups.append({"params": model.backbone_parameters(), "lr": o.lr_backbone, "name": "backbone"})
    # fused: one kernel per step instead of a dozen per tensor (CPU and CUDA; torch >= 2.4)
    optimizer = None
    if config.fused_optimizer:
        try:
            optimizer = torch.optim.AdamW(groups, lr=o.lr, weight_decay=o.weight_decay, fused=True)
        except (RuntimeError, TypeError):  # a device without a fused kernel
            log.info("AdamW: no fused kernel here; using the foreach one")
    if optimizer is None:
        optimizer = torch.optim.AdamW(groups, lr=o.lr, weight_decay=o.weight_decay, foreach=True)
    warm, floor = o.warmup_steps, o.min_lr_ratio
    span = max(1, total_steps - warm)

    def factor(step: int) -> float:
        if warm > 0 and step < warm:
            return (step + 1) / warm
        if o.schedule == "cosine" and total_steps > 0:
            progress = min(1.0, (step - warm) / span)
            return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))
        return 1.0

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    return optimizer, scheduler


class Trainer:
    """One training run.

    Args:
        config: the run's TrainConfig.
        data: directory of labelled episode files.
        out: run directory (``checkpoints/{best,last}``, ``tensorboard/``, ``config.json``).
        resume: continue from ``out/checkpoints/last`` (its policy config must equal ``config``'s).
        progress: show a progress bar (rank 0).

    Raises:
        ConfigError: no episodes, bad settings. EpisodeError: an unusable episode file.
        CheckpointError: ``resume`` without a last checkpoint, or with a different policy config.
    """

    def __init__(self, config: TrainConfig, data: str | Path, out: str | Path, *, resume: bool = False,
                 progress: bool = True):
        self.config, self.data_dir, self.out = config, Path(data), Path(out)
        self.device = resolve_device(config.device)
        self.dist = DistributedContext.from_environment(self.device.type)
        if self.device.type == "cuda" and self.dist.enabled:
            self.device = torch.device("cuda", self.dist.local_rank)
        self.amp_dtype = resolve_precision(config.precision, self.device)
        threads = config.num_threads or max(1, (os.cpu_count() or 1) // self.dist.local_world_size)
        torch.set_num_threads(threads)
        _seed_everything(config.seed + self.dist.rank)
        self.progress = progress and self.dist.is_main
        p = config.policy

        # -- data ------------------------------------------------------------------------
        paths = find_episodes(self.data_dir)
        train_paths, val_paths = split_episodes(paths, config.data.val_fraction, config.seed)
        self.preprocessing = {cam: config.preprocessing_for(cam) for cam in ("top", "tactile")}
        cameras = p.cameras
        load = lambda ps: [load_episode(x, p.state_space, self.preprocessing, cameras, config.data.cache_images)
                           for x in ps]
        self.train_episodes, self.val_episodes = load(train_paths), load(val_paths)
        self.fingerprint = dataset_fingerprint(self.train_episodes + self.val_episodes)
        self.stats = NormalisationStats.from_arrays([e.state for e in self.train_episodes],
                                                    [e.action for e in self.train_episodes],
                                                    p.state_space, config.data.std_floor)

        # -- model -------------------------------------------------------------------------
        self.model = ViTacACT(p)
        self.backbone_init = "random"
        if config.pretrained_backbone:
            for backbone in self.model.backbones.values():
                load_pretrained(backbone, config.pretrained_backbone)
            self.backbone_init = f"imagenet:{config.pretrained_backbone}"
        elif p.backbone_norm == "frozen" and cameras:
            log.warning("backbones use FrozenBatchNorm (meant for ImageNet weights) but start from random init: "
                        "pass --pretrained FILE, or --set policy.backbone_norm=batch to train the norms")
        self.epoch, self.step, self.best_val = 0, 0, math.inf
        self.history: list[EpochRecord] = []
        training_state = None
        if resume:
            last = self.out / "checkpoints" / "last"
            model, _, stats, extra = load_checkpoint(last, expected=p)
            self.model.load_state_dict(model.state_dict())
            self.stats, self.backbone_init = stats, extra.get("backbone_init") or self.backbone_init
            if extra.get("dataset_fingerprint") != self.fingerprint:
                log.warning("resuming on different data than the checkpoint was trained on (%s != %s); "
                            "keeping the checkpoint's normalisation statistics", extra.get("dataset_fingerprint"),
                            self.fingerprint)
            diffs = config_differences(extra.get("train_config") or {}, config.model_dump(mode="json"))
            if diffs:
                log.info("resume: training settings changed since the checkpoint: %s", "; ".join(diffs))
            training_state = load_training_state(last)
            if training_state is None:
                raise CheckpointError(last, "has no training_state.pt: cannot resume the optimiser")
        self.model.to(self.device)
        if config.channels_last:
            self.model.to(memory_format=torch.channels_last)
        self.net: torch.nn.Module = self.model
        if self.dist.enabled:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        if config.compile:  # after DDP, as torch recommends; checkpoints still read self.model
            self.net = torch.compile(self.net)
            log.info("torch.compile: the first steps of training and of validation compile (minutes on a CPU)")
        # -- loaders ---------------------------------------------------------------------
        d = config.data
        common = dict(stats=self.stats, chunk_size=p.chunk_size, preprocessing=self.preprocessing,
                      cameras=cameras, centre_weight_shift=config.loss.centre_weight_shift)
        self.train_set = ChunkDataset(self.train_episodes, samples_per_episode=d.samples_per_episode,
                                      start_share=d.start_share, start_window_s=d.start_window_s, **common)
        self.val_set = ChunkDataset(self.val_episodes, samples_per_episode=d.samples_per_episode,
                                    fixed_seed=config.seed + 1, **common) if self.val_episodes else None
        self.train_sampler = torch.utils.data.DistributedSampler(
            self.train_set, num_replicas=self.dist.world_size, rank=self.dist.rank, shuffle=True, seed=config.seed)
        # Drop a ragged last batch (a batch of one breaks BatchNorm, and small batches are noisy)
        # unless a rank's share is smaller than one batch.
        drop_last = len(self.train_sampler) >= config.batch_size
        self.train_loader = torch.utils.data.DataLoader(
            self.train_set, batch_size=config.batch_size, sampler=self.train_sampler, num_workers=d.num_workers,
            pin_memory=self.device.type == "cuda", persistent_workers=d.num_workers > 0, drop_last=drop_last)
        self.val_loader = None
        if self.val_set is not None:
            sampler = torch.utils.data.DistributedSampler(self.val_set, num_replicas=self.dist.world_size,
                                                          rank=self.dist.rank, shuffle=False)
            self.val_loader = torch.utils.data.DataLoader(self.val_set, batch_size=config.batch_size,
                                                          sampler=sampler, num_workers=0)
        # -- optimiser (after the loaders: the cosine schedule needs the run's step count) ----
        self.optimizer, self.scheduler = build_optimizer(self.model, config,
                                                         total_steps=config.epochs * len(self.train_loader))
        if training_state is not None:
            self.optimizer.load_state_dict(training_state["optimizer"])
            self.scheduler.load_state_dict(training_state["scheduler"])
            self.epoch, self.step = int(training_state["epoch"]), int(training_state["step"])
            self.best_val = float(training_state["best_val"])
            self.history = [EpochRecord(**r) for r in training_state.get("history", [])]
            rng = training_state.get("rng")
            if rng and self.dist.world_size == training_state.get("world_size", 1):
                random.setstate(rng["python"])
                np.random.set_state(rng["numpy"])
                torch.set_rng_state(rng["torch"][self.dist.rank] if self.dist.rank < len(rng["torch"])
                                    else rng["torch"][0])
        self.writer = None
        if self.dist.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.json").write_text(json.dumps(config.model_dump(mode="json"), indent=2))
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.out / "tensorboard"), purge_step=self.step if resume else None)
        n_params = sum(q.numel() for q in self.model.parameters())
        log.info("data: %d train / %d val episodes (%d / %d frames) from %s; fingerprint %s",
                 len(self.train_episodes), len(self.val_episodes), sum(map(len, self.train_episodes)),
                 sum(map(len, self.val_episodes)), self.data_dir, self.fingerprint[:19])
        log.info("model: %.2f M parameters, cameras %s, completion head %s, CVAE %s; backbone init: %s",
                 n_params / 1e6, list(cameras) or "none", p.use_completion_head, p.use_vae,
                 "ImageNet weights from " + config.pretrained_backbone if config.pretrained_backbone
                 else "random (no --pretrained file given)")
        log.info("device %s, precision %s, %d threads, world size %d%s", self.device,
                 "bf16 autocast" if self.amp_dtype else "fp32", threads, self.dist.world_size,
                 f", resuming at epoch {self.epoch}" if resume else "")

    # -- one batch ---------------------------------------------------------------------------
    def _forward(self, batch: dict[str, torch.Tensor], train: bool) -> LossTerms:
        return compute_loss(self.net, batch, self.config, self.device, self.amp_dtype, train)

    def train_step(self, batch: dict[str, torch.Tensor]) -> LossTerms:
        """One optimiser step on ``batch``; returns its loss terms."""
        terms = optimiser_step(self.net, self.optimizer, self.scheduler, batch, self.config, self.device,
                               self.amp_dtype)
        self.step += 1
        return terms

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Mean loss terms over the validation starts (all ranks; empty without a split)."""
        if self.val_loader is None:
            return {}
        self.net.eval()
        sums, n = [0.0] * len(TERMS), 0
        for batch in self.val_loader:
            terms = self._forward(batch, train=False)
            b = batch["state"].shape[0]
            sums = [s + b * float(getattr(terms, t).detach()) for s, t in zip(sums, TERMS)]
            n += b
        *sums, n = self.dist.sum(sums + [float(n)])
        return {t: s / max(n, 1.0) for t, s in zip(TERMS, sums)}

    # -- the run ------------------------------------------------------------------------------
    def _save(self, name: str, val_loss: float | None, with_state: bool) -> None:
        state = None
        if with_state:
            rng_torch = [torch.get_rng_state()]
            state = {"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                     "epoch": self.epoch, "step": self.step, "best_val": self.best_val,
                     "history": [dataclasses.asdict(r) for r in self.history], "world_size": self.dist.world_size,
                     "rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": rng_torch}}
        save_checkpoint(self.out / "checkpoints" / name, self.model, self.stats, preprocessing=self.preprocessing,
                        train_config=self.config.model_dump(mode="json"), dataset_fingerprint=self.fingerprint,
                        epoch=self.epoch, step=self.step, val_loss=val_loss, backbone_init=self.backbone_init,
                        training_state=state)

    def _log(self, record: EpochRecord) -> None:
        if self.writer is None:
            return
        with open(self.out / "history.jsonl", "a") as f:
            f.write(json.dumps(dataclasses.asdict(record)) + "\n")
        for split, terms in (("train", record.train), ("val", record.val)):
            for k, v in terms.items():
                self.writer.add_scalar(f"{split}/{k}", v, record.epoch)
        for g in self.optimizer.param_groups:
            self.writer.add_scalar(f"lr/{g.get('name', 'group')}", g["lr"], record.epoch)
        self.writer.add_scalar("perf/samples_per_s", record.samples / max(record.seconds, 1e-9), record.epoch)
        self.writer.flush()

    def fit(self, epochs: int | None = None) -> list[EpochRecord]:
        """Train until ``epochs`` (default ``config.epochs``) epochs are done; returns the history."""
        cfg = self.config
        total = cfg.epochs if epochs is None else epochs
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=self.epoch, unit="epoch", dynamic_ncols=True)
        try:
            while self.epoch < total:
                t0 = time.perf_counter()
                self.train_sampler.set_epoch(self.epoch)
                sums, n = [0.0] * len(TERMS), 0
                for batch in self.train_loader:
                    terms = self.train_step(batch)
                    b = batch["state"].shape[0]
                    sums = [s + b * float(getattr(terms, t).detach()) for s, t in zip(sums, TERMS)]
                    n += b
                    if self.writer is not None:
                        self.writer.add_scalar("step/total", float(terms.total.detach()), self.step)
                *sums, n_all = self.dist.sum(sums + [float(n)])
                train = {t: s / max(n_all, 1.0) for t, s in zip(TERMS, sums)}
                self.epoch += 1
                validate = self.epoch % cfg.val_every == 0 or self.epoch == total
                val = self.validate() if validate else {}
                if not all(math.isfinite(v) for v in train.values()):
                    raise FloatingPointError(f"non-finite training loss at epoch {self.epoch}: {train}")
                record = EpochRecord(self.epoch, self.step, train, val, time.perf_counter() - t0, int(n_all))
                self.history.append(record)
                self._log(record)
                score = val.get("total", train["total"]) if (val or self.val_loader is None) else None
                if self.dist.is_main:
                    if score is not None and score < self.best_val:
                        self.best_val = score
                        self._save("best", val.get("total"), with_state=False)
                    if self.epoch % cfg.checkpoint_every == 0 or self.epoch == total:
                        self._save("last", val.get("total"), with_state=True)
                self.dist.barrier()
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{train['total']:.4f}", val=f"{val['total']:.4f}" if val else "-")
        finally:
            if bar is not None:
                bar.close()
            if self.writer is not None:
                self.writer.flush()
        if self.dist.enabled:
            self.check_replicas()
        return self.history

    def check_replicas(self) -> float:
        """Verify every DDP rank holds the same weights (a desync would make checkpoints lie).

        Returns the weight checksum (sum of all parameters, float64).

        Raises:
            RuntimeError: the ranks' checksums differ.
        """
        with torch.no_grad():
            checksum = float(sum(p.double().sum() for p in self.model.parameters()))
        total, total_sq = self.dist.sum([checksum, checksum * checksum])
        n = self.dist.world_size
        spread = max(total_sq / n - (total / n) ** 2, 0.0) ** 0.5
        if spread > 1e-6 * max(1.0, abs(checksum)):
            raise RuntimeError(f"DDP replicas diverged: rank {self.dist.rank} checksum {checksum}, "
                               f"spread over ranks {spread}")
        log.info("rank %d/%d: DDP replicas in sync (weight checksum %.9g)", self.dist.rank, n, checksum)
        return checksum

    def close(self) -> None:
        """Close TensorBoard and leave the process group."""
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        self.dist.close()
