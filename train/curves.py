"""Training curves: read a run's ``history.jsonl`` and plot every loss term (train and val) to a PNG."""
from __future__ import annotations

import json
from pathlib import Path

from vitac.runtime.errors import ConfigError

__all__ = ["plot_curves", "read_history"]

TERMS = ("total", "center", "kl", "task", "l1")


def read_history(run: str | Path) -> list[dict]:
    """The epoch records of ``run/history.jsonl`` (the last record per epoch wins after a resume).

    Raises:
        ConfigError: the run has no history.
    """
    path = Path(run) / "history.jsonl"
    if not path.is_file():
        raise ConfigError("run", str(run), "no history.jsonl (not a training run directory?)")
    by_epoch: dict[int, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            by_epoch[int(rec["epoch"])] = rec
    return [by_epoch[e] for e in sorted(by_epoch)]


def plot_curves(run: str | Path, out: str | Path | None = None) -> Path:
    """Plot every loss term per epoch (log scale) to ``out`` (default ``run/curves.png``); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    history = read_history(run)
    out = Path(out) if out else Path(run) / "curves.png"
    fig, axes = plt.subplots(1, len(TERMS), figsize=(4 * len(TERMS), 3.2))
    epochs = [r["epoch"] for r in history]
    for ax, term in zip(axes, TERMS):
        for split, style in (("train", "-"), ("val", "--")):
            pts = [(e, r[split][term]) for e, r in zip(epochs, history) if term in r.get(split, {})]
            if pts and any(v > 0 for _, v in pts):
                ax.plot([p[0] for p in pts], [max(p[1], 1e-8) for p in pts], style, label=split)
        ax.set_title(term)
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle(f"training curves: {Path(run).name}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(out)
    return out
