"""Does a policy's completion head see the end? Replay exported models on labelled demonstrations.

For every ``--every``-th frame ``t`` of each episode in ``--episodes`` the recorded state and
images, through each model's own preprocessing, go to the model; its first completion
``Î_t`` (paper eq. 8, section IV-C) is set against the label ``I_t = s_t / L`` (the true arc
length over the traced length). A head that measures distance travelled reads
``s_t / L_usual`` and so lags (``L < L_usual``) or leads (``L > L_usual``) by the ratio of the
lengths; a head that sees the end reads ``I_t`` whatever ``L``. Figures per model and object:

- ``end_mae``: mean ``|Î_t - I_t|`` over the frames with ``I_t >= 0.7`` (the end of the trace);
- ``at_end``: ``Î`` at the first frame with ``I_t >= 0.97`` (the expert's stop is about there);
- ``stop_at``: ``I_t`` at the first frame with ``Î_t >= threshold`` (the open-loop stop point:
  below 0.95 an early stop, none = an over-trace), and ``slope``: the least-squares
  ``Î ~ a I + b`` slope over the frames with ``I_t >= 0.3`` per episode, against the episode's
  length ratio ``L / L_preset`` (a distance head's slope falls with the ratio).

Open loop on the expert's frames, not the policy's own closed loop: a diagnostic beside
``vitac eval``, not a success rate. docs/simulator-mujoco.md (session 8) has what it shows::

    .venv/bin/python docs/experiments/completion_sees_the_end.py --episodes DEMOS \\
        --model fixed=runs/a/policy.onnx --model jitter=runs/b/policy.onnx --plot out.png --json out.json
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vitac.runtime.episode import Episode, list_episodes
from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
from vitac.runtime.sim.objects import get_preset


def replay_completion(policy: OnnxPolicy, episode: Episode, every: int) -> tuple[np.ndarray, np.ndarray]:
    """(I_t, Î_t) on every ``every``-th frame of ``episode``."""
    pre = policy.preprocessing
    qpos = np.asarray(episode.qpos, np.float32)
    truth = np.asarray(episode.labels.completion, float)
    idx = np.arange(0, len(episode), max(1, every))
    pred = np.empty(len(idx))
    for j, t in enumerate(idx):
        top, tactile = (pre[cam].episode_image(lambda i, cam=cam: episode.image(cam, i), int(t))
                        for cam in ("top", "tactile"))
        pred[j] = float(np.asarray(policy.predict(qpos[t], top, tactile).completion)[0])
    return truth[idx], pred


def episode_figures(truth: np.ndarray, pred: np.ndarray, threshold: float) -> dict[str, float | None]:
    """The module docstring's figures of one replayed episode."""
    end = truth >= 0.7
    i_end = np.flatnonzero(truth >= 0.97)
    i_stop = np.flatnonzero(pred >= threshold)
    mid = truth >= 0.3
    slope = float(np.polyfit(truth[mid], pred[mid], 1)[0]) if mid.sum() >= 3 else None
    return {"end_mae": float(np.abs(pred[end] - truth[end]).mean()) if end.any() else None,
            "at_end": float(pred[i_end[0]]) if len(i_end) else None,
            "stop_at": float(truth[i_stop[0]]) if len(i_stop) else None, "slope": slope}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", required=True, help="directory of labelled demonstrations")
    p.add_argument("--model", action="append", required=True, help="NAME=PATH of an exported .onnx (repeat)")
    p.add_argument("--every", type=int, default=3, help="replay every n-th frame (default 3)")
    p.add_argument("--threshold", type=float, default=0.985, help="completion stop threshold (default 0.985)")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (default 1)")
    p.add_argument("--plot", help="write a PNG: predicted against true completion per object and model")
    p.add_argument("--json", help="write the per-episode figures as JSON")
    args = p.parse_args()
    models = dict(m.split("=", 1) for m in args.model)
    cpu = OnnxPolicyConfig(providers=["cpu"], intra_op_threads=args.threads)
    policies = {name: OnnxPolicy.load(path, cpu) for name, path in models.items()}
    rows, curves = [], []
    for path in list_episodes(args.episodes):
        with Episode.open(path) as ep:
            obj = ep.meta.object
            traced = (ep.meta.extra or {}).get("preset", {}).get("length_m")
            if traced is None or ep.labels is None:
                raise SystemExit(f"{path}: not a labelled simulator demonstration (needs meta.extra.preset.length_m "
                                 f"and completion labels; write them with vitac sim collect)")
            ratio = float(traced) / get_preset(obj).length_m
            for name, pol in policies.items():
                truth, pred = replay_completion(pol, ep, args.every)
                fig = episode_figures(truth, pred, args.threshold)
                rows.append({"model": name, "object": obj, "episode": path.name, "length_ratio": ratio, **fig})
                curves.append((name, obj, ratio, truth, pred))
                print(f"{name:<10} {obj:<9} {path.name:<18} L/L0 {ratio:.3f}  " + "  ".join(
                    f"{k} {'-' if v is None else f'{v:.3f}'}" for k, v in fig.items()), flush=True)
    print()
    for name in policies:
        for obj in sorted({r["object"] for r in rows}):
            rs = [r for r in rows if r["model"] == name and r["object"] == obj]
            vals = {k: [r[k] for r in rs if r[k] is not None] for k in ("end_mae", "at_end", "stop_at")}
            over = sum(r["stop_at"] is None for r in rs)
            early = sum(r["stop_at"] is not None and r["stop_at"] < 0.95 for r in rs)
            print(f"{name:<10} {obj:<9} n {len(rs)}  end_mae {np.mean(vals['end_mae']):.3f}  "
                  f"at_end {np.mean(vals['at_end']):.3f}  open-loop stops: {early} early, {over} none (over-trace)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if args.plot:
        _plot(curves, list(policies), Path(args.plot))


def _plot(curves: list, names: list[str], out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = sorted({c[1] for c in curves})
    fig, axes = plt.subplots(len(names), len(objects), figsize=(3.2 * len(objects), 3.0 * len(names)),
                             squeeze=False, sharex=True, sharey=True, layout="constrained")
    cmap = plt.get_cmap("viridis")
    for (name, obj, ratio, truth, pred) in curves:
        ax = axes[names.index(name)][objects.index(obj)]
        ax.plot(truth, pred, color=cmap((ratio - 0.7) / 0.3), lw=1.0)
    for i, name in enumerate(names):
        for j, obj in enumerate(objects):
            ax = axes[i][j]
            ax.plot([0, 1], [0, 1], "k--", lw=0.7)
            ax.set_xlim(0.1, 1.02)
            ax.set_ylim(0.0, 1.05)
            ax.set_title(f"{name}: {obj}", fontsize=9)
            if i == len(names) - 1:
                ax.set_xlabel("true completion s / L")
            if j == 0:
                ax.set_ylabel("predicted completion")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0.7, 1.0))
    fig.colorbar(sm, ax=axes, label="traced length / preset length", shrink=0.8)
    fig.savefig(out, dpi=110)
    print(f"plot: {out}")


if __name__ == "__main__":
    main()
