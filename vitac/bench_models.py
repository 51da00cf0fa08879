"""Models the runtime's benches time but cannot build: a random-weight ONNX export, made once and cached.

``vitac bench control`` without ``--model`` times a ``paper``-size (or ``--config small``)
model with seed-0 random weights. Building it needs the training and export code (torch),
which the torch-free runtime may neither import nor start (tests/test_dependency_rule.py),
so the bench dispatcher (:mod:`vitac.bench_cli`) builds it here, in a separate process
(``python -m vitac.export.bench_model``, so torch never loads into the timed process), and
hands the file to the runtime bench as ``BenchOptions.model``.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from vitac.runtime.errors import ModelError

__all__ = ["cached_random_model"]


def cached_random_model(config: str) -> Path:
    """A random-init ``config``-size model exported once (subprocess, needs the [train] extra).

    Cached as ``$VITAC_CACHE/bench/<config>_random_seed0.onnx`` (default ``~/.cache/vitac``).

    Raises:
        ModelError: the export failed (the message says to pass ``--model``).
    """
    cache = Path(os.environ.get("VITAC_CACHE", Path.home() / ".cache" / "vitac")) / "bench"
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"{config}_random_seed0.onnx"
    if path.is_file():
        return path
    print(f"[bench] exporting a random-weight {config} model to {path} (once)", file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp) / path.name
        proc = subprocess.run([sys.executable, "-m", "vitac.export.bench_model", config, str(tmp_path)],
                              capture_output=True, text=True, timeout=1800)
        if proc.returncode != 0 or not tmp_path.is_file():
            raise ModelError(f"could not export a {config} model for the bench (is the [train] extra installed?); "
                             f"pass --model FILE instead. {proc.stderr[-800:]}")
        os.replace(tmp_path, path)
    return path
