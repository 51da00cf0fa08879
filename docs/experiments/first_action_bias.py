"""Where does a policy put its first action? Open loop at frame 0 of recorded demonstrations.

For each model and each episode of its directory, the recorded state and images of frame 0
(through the model's own preprocessing, the start frame included) go to the model, and the
first action of the chunk is set against the recorded one. The scripted expert starts at
rest, so the recorded first action is the measured pose. Figures per model: the median
error of each TCP ``x, y, z`` [mm] (base frame), the median and 90th percentile of its norm,
and the share of episodes whose right TCP goes more than 15 mm up and toward the holding
arm (``e_y + e_z > 15 mm``): at the tracing start the capsules have 17-19 mm of clearance
and the check's margin is 5 mm. With ``--over-time``, the right TCP's error is also taken
over each episode's first second and over the rest, to see what a recipe that weights the
start (``data.start_share``) gains there and pays elsewhere. docs/simulator-mujoco.md
(sessions 9 and 10) has what it shows::

    .venv/bin/python docs/experiments/first_action_bias.py \\
        --model A=runs/a/policy.onnx:demos-a --model M=runs/m/policy.onnx:demos-m [--over-time] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vitac.runtime.episode import Episode, list_episodes
from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig


def first_action_errors(policy: OnnxPolicy, directory: Path) -> np.ndarray:
    """(n_episodes, 2, 3) first predicted minus recorded TCP positions [m], left then right."""
    pre = policy.preprocessing
    out = []
    for path in list_episodes(directory):
        with Episode.open(path) as episode:
            top, tactile = (pre[cam].episode_image(lambda i, cam=cam: episode.image(cam, i), 0)
                            for cam in ("top", "tactile"))
            chunk = np.asarray(policy.predict(np.asarray(episode.qpos[0], np.float32), top, tactile).actions)
            recorded = np.asarray(episode.action[0], float)
            out.append([chunk[0, 0:3] - recorded[0:3], chunk[0, 7:10] - recorded[7:10]])
    return np.asarray(out)


def action_errors_over_time(policy: OnnxPolicy, directory: Path, window_s: float = 1.0,
                            every_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Right-TCP error norms [m] of the chunk's first action against the recorded action, open loop.

    Every 0.1 s of each episode's first ``window_s`` seconds, and every ``every_s`` seconds
    after it (frames read through the model's preprocessing, the start frame included).

    Returns:
        (errors inside the window, errors after it), each flat over episodes and frames.
    """
    pre = policy.preprocessing
    inside, after = [], []
    for path in list_episodes(directory):
        with Episode.open(path) as episode:
            fps, n = episode.meta.fps, len(episode)
            window = int(round(window_s * fps))
            frames = list(range(0, min(window, n), max(1, round(0.1 * fps))))
            frames += list(range(window, n, max(1, round(every_s * fps))))
            for t in frames:
                top, tactile = (pre[cam].episode_image(lambda i, cam=cam: episode.image(cam, i), t)
                                for cam in ("top", "tactile"))
                chunk = np.asarray(policy.predict(np.asarray(episode.qpos[t], np.float32), top, tactile).actions)
                error = float(np.linalg.norm(chunk[0, 7:10] - np.asarray(episode.action[t], float)[7:10]))
                (inside if t < window else after).append(error)
    return np.asarray(inside), np.asarray(after)


def figures(errors: np.ndarray) -> dict[str, object]:
    """The per-model figures of the module docstring, in [mm]."""
    mm = errors * 1e3
    norm = np.linalg.norm(mm, axis=2)
    return {"episodes": int(len(mm)),
            "left_median_xyz_mm": np.round(np.median(mm[:, 0], axis=0), 1).tolist(),
            "right_median_xyz_mm": np.round(np.median(mm[:, 1], axis=0), 1).tolist(),
            "left_norm_median_mm": round(float(np.median(norm[:, 0])), 1),
            "right_norm_median_mm": round(float(np.median(norm[:, 1])), 1),
            "right_norm_p90_mm": round(float(np.percentile(norm[:, 1], 90)), 1),
            "right_up_and_in_over_15mm": round(float(np.mean(mm[:, 1, 1] + mm[:, 1, 2] > 15.0)), 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", action="append", required=True,
                   help="NAME=MODEL.onnx:EPISODE_DIR, the model and its training demonstrations (repeat)")
    p.add_argument("--over-time", action="store_true",
                   help="also the right TCP's first-action error over each episode's first second "
                        "(every 0.1 s) against the rest (every 0.5 s)")
    p.add_argument("--json", help="write the figures as JSON")
    args = p.parse_args()
    doc = {}
    for spec in args.model:
        name, _, rest = spec.partition("=")
        model, _, directory = rest.rpartition(":")
        if not name or not model or not directory:
            p.error(f"--model {spec!r}: expected NAME=MODEL.onnx:EPISODE_DIR")
        policy = OnnxPolicy.load(model, OnnxPolicyConfig(providers=["cpu"], intra_op_threads=1))
        doc[name] = figures(first_action_errors(policy, Path(directory)))
        f = doc[name]
        print(f"{name:8s} n {f['episodes']:3d}  right TCP [mm]: median x/y/z {f['right_median_xyz_mm']}, "
              f"|e| median {f['right_norm_median_mm']}, p90 {f['right_norm_p90_mm']}, "
              f"up-and-in > 15 mm {f['right_up_and_in_over_15mm']:.2f}; left |e| median {f['left_norm_median_mm']}")
        if args.over_time:
            inside, after = (1e3 * e for e in action_errors_over_time(policy, Path(directory)))
            f["right_norm_median_first_second_mm"] = round(float(np.median(inside)), 1)
            f["right_norm_median_after_mm"] = round(float(np.median(after)), 1)
            print(f"{'':8s} right TCP |e| median over the first second {f['right_norm_median_first_second_mm']} mm "
                  f"({len(inside)} frames), after it {f['right_norm_median_after_mm']} mm ({len(after)} frames)")
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
