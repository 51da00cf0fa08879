"""Where does a policy put its first action? Open loop at frame 0 of recorded demonstrations.

For each model and each episode of its directory, the recorded state and images of frame 0
(through the model's own preprocessing, the start frame included) go to the model, and the
first action of the chunk is set against the recorded one. The scripted expert starts at
rest, so the recorded first action is the measured pose. Figures per model: the median
error of each TCP ``x, y, z`` [mm] (base frame), the median and 90th percentile of its norm,
and the share of episodes whose right TCP goes more than 15 mm up and toward the holding
arm (``e_y + e_z > 15 mm``): at the tracing start the capsules have 17-19 mm of clearance
and the check's margin is 5 mm. docs/simulator-mujoco.md (session 9) has what it shows::

    .venv/bin/python docs/experiments/first_action_bias.py \\
        --model A=runs/a/policy.onnx:demos-a --model M=runs/m/policy.onnx:demos-m [--json out.json]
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
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
