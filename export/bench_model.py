"""``python -m vitac.export.bench_model CONFIG OUT``: a random-init ONNX model for timing benches.

The runtime's control bench (``vitac bench control`` without ``--model``) runs this in a
subprocess, so the torch-free runtime never imports the training or export code: a
``CONFIG``-size (``paper`` / ``small``) model with seed-0 random weights, exported without
verification (its outputs are timed, not used).
"""
from __future__ import annotations

import sys

import numpy as np
import torch

from vitac.export.pipeline import ExportOptions, build_export, write_model
from vitac.train.configuration import preset
from vitac.train.model import ViTacACT
from vitac.train.normalisation import NormalisationStats


def build_random_model(config: str, out: str) -> None:
    """Export a seed-0 random ``config`` model to ``out``."""
    torch.manual_seed(0)
    cfg = preset(config)
    model = ViTacACT(cfg.policy).eval()
    rng = np.random.default_rng(0)
    states = [0.3 + 0.05 * rng.standard_normal((64, 16))]
    stats = NormalisationStats.from_arrays(states, states)
    extra = {"preprocessing": {c: cfg.preprocessing_for(c) for c in ("top", "tactile")},
             "train_config": cfg.model_dump(mode="json"), "dataset_fingerprint": None}
    art = build_export(model, cfg.policy, stats, extra, ExportOptions(verify=False, quiet=True))
    write_model(art.model, out)


if __name__ == "__main__":
    build_random_model(sys.argv[1], sys.argv[2])
