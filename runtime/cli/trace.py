"""``vitac trace``: run one tracing episode (simulator or robot) and print its outcome.

``vitac trace --sim --object cable --model model.onnx`` runs one episode on the embedded
simulator in simulated time (``--realtime`` paces it at wall-clock time, as the daemon
does), records it under ``--episodes-dir`` and prints the outcome (``--json``: one JSON
document on stdout). ``--expert`` runs the simulator's scripted expert instead of a model.
Without ``--sim``, ``--robot robot.yaml`` names the daemon config of a real YuMi (EGM
backend); the run is recorded the same way and its outcome is left for a person to label.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vitac.runtime.config import ConfigModel

__all__ = ["add_arguments", "run"]


class _DaemonDoc(ConfigModel):
    """The parts of a daemon ``robot.yaml`` that ``vitac trace --robot`` and ``vitac record --robot`` read
    (others are ignored)."""

    model_config = {"extra": "ignore"}
    backend: str = "egm"
    model: str | None = None
    episodes_dir: str = "episodes"
    robot: dict = {}
    controller: dict = {}
    teleop: dict = {}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="the embedded simulator")
    src.add_argument("--robot", type=Path, help="daemon config (robot.yaml) of a real robot (backend: egm)")
    parser.add_argument("--object", default="cable", help="simulator object preset (default cable)")
    parser.add_argument("--model", type=Path, default=None, help="exported ONNX policy")
    parser.add_argument("--expert", action="store_true", help="simulator only: the scripted expert as the policy")
    parser.add_argument("--seed", type=int, default=0, help="simulator scene seed")
    parser.add_argument("--episodes-dir", type=Path, default=Path("episodes"), help="where the episode is recorded")
    parser.add_argument("--config", type=Path, default=None, help="controller settings (YAML, ControllerConfig)")
    parser.add_argument("--realtime", action="store_true", help="simulator at wall-clock time (threads)")
    parser.add_argument("--image-size", type=int, default=None, help="simulator camera size [px] (default 480)")
    parser.add_argument("--engine", choices=["geometric", "mujoco"], default=None,
                        help="simulator engine (default geometric; mujoco needs the 'sim' extra)")
    parser.add_argument("--threshold", type=float, default=None, help="completion threshold for this run")
    parser.add_argument("--max-duration", type=float, default=None, help="maximum duration [s]")
    parser.add_argument("--latency", type=float, default=None,
                        help="simulated clock: modelled inference latency [s] (default: measured)")
    parser.add_argument("--sync", action="store_true", help="synchronous inference (comparison only)")
    parser.add_argument("--pretrace", action="store_true",
                        help="run the pre-trace sequence first (open, slow checked move to the start posture, "
                             "tactile reference, close, confirm contact); the simulator starts from the ready posture")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")


def _controller_overrides(args: argparse.Namespace) -> dict:
    from vitac.runtime.config import load_config
    from vitac.runtime.control.config import ControllerConfig

    data = load_config(ControllerConfig, args.config).model_dump(exclude_unset=True) if args.config else {}
    if args.latency is not None:
        data["sim_inference_latency_s"] = args.latency
    if args.sync:
        data["inference_mode"] = "sync"
    return data


def run(args: argparse.Namespace) -> int:
    from vitac.runtime.control import TraceParams, build_controller_from_config, build_sim_controller
    from vitac.runtime.errors import ConfigError

    if args.sim:
        if args.model is None and not args.expert:
            raise ConfigError("--model", None, "give an exported ONNX model, or --expert for the scripted expert")
        controller = build_sim_controller(args.object, model=args.model, episodes_dir=args.episodes_dir,
                                          seed=args.seed, realtime=args.realtime,
                                          config=_controller_overrides(args),
                                          policy="expert" if args.expert else "onnx", image_size=args.image_size,
                                          sim_overrides={"engine": args.engine} if args.engine else None)
    else:
        from vitac.runtime.config import load_config

        doc = load_config(_DaemonDoc, args.robot).model_dump()
        if args.model is not None:
            doc["model"] = str(args.model)
        doc.setdefault("controller", {}).update(_controller_overrides(args))
        doc["episodes_dir"] = str(args.episodes_dir)
        controller = build_controller_from_config(doc)
    try:
        params = TraceParams(object_label=None if args.sim else args.object, completion_threshold=args.threshold,
                             max_duration_s=args.max_duration)
        if args.pretrace:
            report = controller.prepare(params)
            print(report.format(), file=sys.stderr, flush=True)
            if not report.ok:
                if args.json:
                    print(json.dumps({"pretrace": report.to_dict()}, default=float))
                return 1
        if not args.json:
            print(f"tracing ({'sim ' + args.object if args.sim else 'robot'}) ...", file=sys.stderr, flush=True)
        summary = controller.run_episode(params, timeout=3600)
    finally:
        controller.close()
    doc = {"episode_id": summary.episode_id, "path": str(summary.path) if summary.path else None,
           "state": summary.state.value, "stop_reason": summary.stop_reason,
           "fault": None if summary.fault is None else summary.fault.to_dict(), "steps": summary.steps,
           "duration_s": summary.duration_s, "outcome": summary.outcome, "timing": summary.timing}
    if args.json:
        print(json.dumps(doc, default=float))
    else:
        o = summary.outcome or {}
        print(f"episode {summary.episode_id}: {summary.state.value} ({summary.stop_reason}) after "
              f"{summary.duration_s:.2f} s, {summary.steps} steps")
        if summary.fault is not None:
            print(f"  fault {summary.fault.kind.value}: {summary.fault.message}")
        if o.get("outcome"):
            print(f"  outcome {o['outcome']}, completion ratio {o.get('completion_ratio', float('nan')):.3f}")
        print(f"  recorded in {summary.path}")
    return 0 if summary.state.value in ("completed", "stopped") else 1
