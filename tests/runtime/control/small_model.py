"""Export a random-init ``small`` model whose normalisation centres actions on the sim's start pose (test helper)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def export_small_model(out: Path, start_state: np.ndarray, overrides: dict | None = None) -> Path:
    """Write ``out`` (.onnx): the small preset (with ``overrides``, dotted keys), random weights (seed 0),
    actions ~ start_state +- a few 0.1 mm (std floored at 1e-4)."""
    import torch

    from vitac.export.pipeline import ExportOptions, build_export, write_model
    from vitac.train.configuration import preset
    from vitac.train.model import ViTacACT
    from vitac.train.normalisation import NormalisationStats

    torch.manual_seed(0)
    cfg = preset("small", overrides)
    model = ViTacACT(cfg.policy).eval()
    rng = np.random.default_rng(0)
    states = [np.asarray(start_state, float) + 1e-4 * rng.standard_normal((40, 16))]
    stats = NormalisationStats.from_arrays(states, states, std_floor=1e-4)
    extra = {"preprocessing": {c: cfg.preprocessing_for(c) for c in ("top", "tactile")},
             "train_config": cfg.model_dump(mode="json"), "dataset_fingerprint": None}
    # the TorchScript exporter: 4x faster to export than dynamo; the runtime contract is the same
    art = build_export(model, cfg.policy, stats, extra, ExportOptions(verify=False, quiet=True, exporter="torchscript"))
    return write_model(art.model, out)
