"""Where does the tactile image show the free end? The free-end finder on simulated demonstrations.

For every frame of each simulated episode in ``--episodes`` (directories of ``.hdf5`` files
with ``/sim`` truth), the controller's extraction
(:meth:`~vitac.runtime.contact.ContactExtractor.extract_with_free_end`, against the
episode's gel reference frame) is set against the truth's ``remaining_m``: the object length
still ahead of the pad centre. Figures per object and for the rods and hems:

- ``found_le_8mm`` / ``found_le_10mm``: share of the frames with the truth's end 0-8 mm
  (0-10 mm) ahead of the pad centre in which an end is found;
- ``error_mm``: median and 5 / 95 % of ``ahead - remaining`` [mm] over the frames with the end
  0-12 mm ahead and found (``ahead`` = the finder's distance, a fraction of the image width
  times ``extra.tactile_pad.width_m``);
- ``false``: frames where an end is found while more than 15 mm is left, and the largest
  trace fraction ``1 - remaining / L`` at which that happens (the stop rule's gate must sit
  above it: runtime/control/completion_stop.py).

``--plot`` draws ``ahead`` against the truth for each object. Offline, on the expert's frames:
a check of the cue, not a success rate. docs/simulator-mujoco.md (session 13) has what it shows::

    .venv/bin/python docs/experiments/free_end_in_demos.py --episodes SEEN_DEMOS UNSEEN_DEMOS \\
        --json out.json --plot out.png
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vitac.runtime.contact import ContactExtractor
from vitac.runtime.episode import Episode, list_episodes

RODS = ("cable", "shoelace", "rope")


def scan_episode(path: Path) -> dict[str, np.ndarray | str]:
    """``remaining`` [m], ``ahead`` [m] (NaN: no end found), ``length`` [m] per frame of one episode."""
    with Episode.open(path) as ep:
        if "remaining_m" not in ep.sim:
            raise SystemExit(f"{path}: no /sim/remaining_m (not a simulated episode)")
        width_m = float(ep.meta.extra.get("tactile_pad", {}).get("width_m", 0.024))
        extractor = ContactExtractor(reference=ep.tactile_reference)
        ahead = np.full(len(ep), np.nan)
        for i in range(len(ep)):
            _, end = extractor.extract_with_free_end(ep.image("tactile", i))
            if end is not None:
                ahead[i] = end.ahead_fraction * width_m
        return {"object": ep.meta.object, "remaining": np.asarray(ep.sim["remaining_m"], float),
                "length": np.asarray(ep.sim["length_m"], float), "ahead": ahead}


def figures(scans: list[dict]) -> dict[str, float | int | None]:
    """The module docstring's figures over the frames of ``scans``."""
    rem = np.concatenate([s["remaining"] for s in scans])
    ahead = np.concatenate([s["ahead"] for s in scans])
    frac = 1.0 - rem / np.concatenate([s["length"] for s in scans])
    found = np.isfinite(ahead)
    near8, near10, near12 = ((rem > 0) & (rem <= d) for d in (0.008, 0.010, 0.012))
    err = (ahead - rem)[found & near12] * 1e3
    false = found & (rem > 0.015)
    return {"frames": int(rem.size),
            "found_le_8mm": float(found[near8].mean()) if near8.any() else None,
            "found_le_10mm": float(found[near10].mean()) if near10.any() else None,
            "error_mm_median": float(np.median(err)) if err.size else None,
            "error_mm_p5": float(np.percentile(err, 5)) if err.size else None,
            "error_mm_p95": float(np.percentile(err, 95)) if err.size else None,
            "false": int(false.sum()), "false_max_trace_fraction": float(frac[false].max()) if false.any() else None}


def plot(scans: list[dict], out: Path) -> None:
    """Top row: found vs truth near the end; bottom row: where along the trace an end is found."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = sorted({s["object"] for s in scans})
    fig, axes = plt.subplots(2, len(objects), figsize=(3.0 * len(objects), 5.6), squeeze=False)
    for j, obj in enumerate(objects):
        mine = [s for s in scans if s["object"] == obj]
        ax = axes[0][j]
        for s in mine:
            keep = s["remaining"] <= 0.015
            ax.plot(s["remaining"][keep] * 1e3, s["ahead"][keep] * 1e3, ".", ms=2, alpha=0.5)
        ax.plot([0, 15], [0, 15], "k-", lw=0.6)
        ax.axhline(0.33 * 24, color="tab:red", lw=0.6, ls="--")
        ax.set(title=obj, xlabel="truth: end ahead of the centre [mm]", xlim=(0, 15), ylim=(-4, 12))
        frac = np.concatenate([1 - s["remaining"] / s["length"] for s in mine])
        found = np.concatenate([np.isfinite(s["ahead"]) for s in mine])
        far = np.concatenate([s["remaining"] > 0.015 for s in mine])
        bins = np.linspace(0, 1, 41)
        axes[1][j].hist([frac[found & far], frac[found & ~far]], bins=bins, stacked=True,
                        color=["tab:red", "tab:green"], label=["> 15 mm left", "<= 15 mm left"])
        axes[1][j].axvline(0.7, color="k", lw=0.6, ls="--")
        axes[1][j].set(xlabel="trace fraction 1 - remaining / L", xlim=(0, 1))
    axes[0][0].set_ylabel("found in the tactile image [mm]")
    axes[1][0].set_ylabel("frames with an end found")
    axes[1][0].legend(fontsize=7)
    fig.suptitle("The free end in the tactile image, MuJoCo demonstrations (dashed: the stop rule's margin, "
                 "8 mm, and a gate of 0.7 on the trace fraction)")
    fig.tight_layout()
    fig.savefig(out, dpi=100)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", nargs="+", required=True, type=Path, help="directories of simulated episodes")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--plot", type=Path, help="draw found vs truth per object")
    args = ap.parse_args()
    scans = [scan_episode(p) for d in args.episodes for p in list_episodes(d)]
    out = {obj: figures([s for s in scans if s["object"] == obj]) for obj in sorted({s["object"] for s in scans})}
    out["rods"] = figures([s for s in scans if s["object"] in RODS])
    out["hems"] = figures([s for s in scans if s["object"] not in RODS])
    out["all"] = figures(scans)
    for name, f in out.items():
        print(f"{name:9s} " + "  ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in f.items()))
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    if args.plot:
        plot(scans, args.plot)


if __name__ == "__main__":
    main()
