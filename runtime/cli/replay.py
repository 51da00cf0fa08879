"""``vitac replay EPISODE --model model.onnx``: the policy open loop on recorded frames, errors vs the recording.

Runs the model on every ``--every``-th frame of the episode (recorded state and images,
the model's own preprocessing) and reports its action error against the recorded actions
(TCP position [m] and orientation [rad] per arm, gripper [m]; joints [rad] in joint space)
and its completion error against the episode's labels; for an episode the controller
recorded with this model, how well the recorded predictions are reproduced. Run it on a
demonstration and on a deployment episode before a robot moves: a large error on
frames the model was trained on means preprocessing skew. ``--json`` prints one JSON
document on stdout. See :mod:`vitac.runtime.control.replay`.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("episode", type=Path, help="episode file (.hdf5)")
    parser.add_argument("--model", type=Path, required=True, help="exported ONNX policy")
    parser.add_argument("--every", type=int, default=1, help="infer on every N-th frame (default 1)")
    parser.add_argument("--max-frames", type=int, default=None, help="at most this many inferences")
    parser.add_argument("--provider", choices=["cpu", "cuda", "tensorrt"], default=None,
                        help="onnxruntime provider (default: the best available)")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")


def run(args: argparse.Namespace) -> int:
    from vitac.runtime.control.factory import load_policy
    from vitac.runtime.control.replay import replay_episode
    from vitac.runtime.episode import Episode

    policy = load_policy(args.model, {"providers": [args.provider]} if args.provider else None)
    with Episode.open(args.episode) as ep:
        report = replay_episode(ep, policy, every=args.every, max_frames=args.max_frames)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print(report.to_table())
    return 0
