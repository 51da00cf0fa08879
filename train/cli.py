"""``vitac train``: train the ViTac-Tracing policy on a directory of labelled episode files.

Examples::

    vitac train --data demos/ --config small --out runs/sim
    vitac train --data demos/ --config paper --out runs/paper --pretrained resnet18-f37072fd.pth
    vitac train --data demos/ --config small --out runs/no_tactile --ablation no_tactile
    vitac train --data demos/ --config small --out runs/sim --set policy.chunk_size=60 --set optim.lr=1e-4
    vitac train --data demos/ --out runs/sim --resume --epochs 600        # continue a run
    torchrun --nproc_per_node 2 -m vitac train --data demos/ --config small --out runs/ddp

``--set KEY=VALUE`` takes a dotted TrainConfig key and a YAML value. ``--resume`` without
``--config`` continues with the run's own ``config.json``.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import yaml

from vitac.runtime.config import build_config
from vitac.runtime.errors import ConfigError

__all__ = ["add_arguments", "build_train_config", "run"]

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="directory of labelled episode files (*.hdf5)")
    parser.add_argument("--out", required=True, help="run directory (checkpoints, tensorboard, history)")
    parser.add_argument("--config", choices=["paper", "small"], default=None,
                        help="preset: paper (480², chunk 60, 15,000 epochs) or small (96², CPU); default paper, "
                             "or the run's own config with --resume")
    parser.add_argument("--ablation", action="append", default=[],
                        choices=["no_vision", "no_tactile", "no_centre_loss", "no_task_loss", "joint_space"],
                        help="a Table I ablation (repeatable)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a dotted config key (YAML value), e.g. policy.d_model=256")
    parser.add_argument("--epochs", type=int, default=None, help="override epochs")
    parser.add_argument("--batch-size", type=int, default=None, help="override batch_size")
    parser.add_argument("--seed", type=int, default=None, help="override seed")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="override device")
    parser.add_argument("--precision", choices=["auto", "fp32", "bf16"], default=None, help="override precision")
    parser.add_argument("--pretrained", default=None, help="local torchvision ResNet18 ImageNet weights file")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--plot", action="store_true", help="write OUT/curves.png at the end")


def _parse_set(items: list[str]) -> dict[str, Any]:
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError("--set", item, "expected KEY=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(key, value, f"not a YAML value: {exc}") from None
    return out


def build_train_config(args: argparse.Namespace):  # noqa: ANN201 - TrainConfig
    """The TrainConfig the arguments describe (preset or the run's own, then ablations, then overrides)."""
    from vitac.train.configuration import ABLATIONS, TrainConfig, apply_overrides, preset

    own = Path(args.out) / "config.json"
    if args.resume and args.config is None and own.is_file():
        config = build_config(TrainConfig, json.loads(own.read_text()), own)
    else:
        config = preset(args.config or "paper")
    overrides: dict[str, Any] = {}
    for name in args.ablation:
        overrides.update(ABLATIONS[name])
    overrides.update(_parse_set(args.set))
    for key, value in (("epochs", args.epochs), ("batch_size", args.batch_size), ("seed", args.seed),
                       ("device", args.device), ("precision", args.precision),
                       ("pretrained_backbone", args.pretrained)):
        if value is not None:
            overrides[key] = value
    return apply_overrides(config, overrides) if overrides else config


def run(args: argparse.Namespace) -> int:
    from vitac.train.curves import plot_curves
    from vitac.train.trainer import Trainer

    config = build_train_config(args)
    trainer = Trainer(config, args.data, args.out, resume=args.resume, progress=not args.no_progress)
    try:
        history = trainer.fit()
    finally:
        trainer.close()
    if trainer.dist.is_main:
        last = history[-1] if history else None
        out = Path(args.out)
        if args.plot and history:
            log.info("curves: %s", plot_curves(out))
        if last is not None:
            val = f"{last.val['total']:.5g}" if last.val else "-"
            print(f"trained {last.epoch} epochs ({last.step} steps): train loss {last.train['total']:.5g}, "
                  f"val loss {val}, best {trainer.best_val:.5g}; checkpoints in {out / 'checkpoints'}")
    return 0
