"""``vitac record``: record demonstrations by teleoperation (paper section IV-A).

``vitac record --sim --object towel --episodes 5 --out data/towel`` records with the
simulated operator (the scripted expert moving a virtual replica): each episode is grasped
by the pre-trace on a fresh scene, recorded until the operator is done, checked by the
health gate, labelled and kept, or discarded and recorded again.

``vitac record --config robot.yaml --object towel --episodes 25 --out data/towel`` (or
``--robot``) records
on the robot with the leader configured under ``teleop:`` in the daemon config; the
terminal drives it: Enter starts an episode (a foot pedal that types Enter works), Enter
stops it, then ``s`` saves, ``d`` discards, ``r`` discards and records again. A failed
health gate says why and offers re-recording.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="the simulator with the simulated operator")
    src.add_argument("--robot", "--config", dest="robot", type=Path,
                     help="daemon config (robot.yaml, backend egm) with a teleop: section")
    parser.add_argument("--object", default="cable", help="what is traced (simulator: the preset)")
    parser.add_argument("--episodes", type=int, default=5, help="episodes to keep (default 5)")
    parser.add_argument("--out", type=Path, required=True, help="directory the episode files go to")
    parser.add_argument("--operator", default=None, help="who teleoperates (recorded; default 'sim-operator'/'operator')")
    parser.add_argument("--seed", type=int, default=0, help="simulator: first scene and operator seed")
    parser.add_argument("--image-size", type=int, default=None, help="simulator camera size [px] (default 480)")
    parser.add_argument("--max-duration", type=float, default=120.0, help="longest episode [s] (default 120)")
    parser.add_argument("--max-attempts", type=int, default=None,
                        help="simulator: give up after this many episodes recorded (default 3 x --episodes)")
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")


def _session(args: argparse.Namespace):
    from vitac.runtime.control import build_sim_controller
    from vitac.runtime.teleop.haptic_alerts import HapticAlerts
    from vitac.runtime.teleop.leader_source import LeaderSource
    from vitac.runtime.teleop.recording import RecordingConfig, RecordingSession
    from vitac.runtime.teleop.sim_leader import SimLeader

    controller = build_sim_controller(args.object, episodes_dir=args.out, seed=args.seed, realtime=False,
                                      image_size=args.image_size)
    leader = SimLeader(controller.plant, seed=args.seed)
    leader.connect()
    pad = controller.plant.env.pad
    alerts = HapticAlerts(pad_half_height_px=pad.image_height_px / 2.0, pad_centre_px=tuple(pad.centre_px))
    source = LeaderSource(leader, controller.kin, alerts=alerts, fps=30.0)
    config = RecordingConfig(object=args.object, operator=args.operator or "sim-operator", episodes=args.episodes,
                             pretrace=True, max_duration_s=args.max_duration)
    return controller, leader, RecordingSession(controller, source, config)


def _record_sim(args: argparse.Namespace) -> dict:
    from vitac.runtime.errors import ControllerError

    controller, leader, session = _session(args)
    attempts, rows = 0, []
    limit = args.max_attempts or 3 * args.episodes
    try:
        while session.state != "done" and attempts < limit:
            attempts += 1
            t0 = time.perf_counter()
            try:
                episode_id = session.start_episode()
            except ControllerError as exc:
                rows.append({"attempt": attempts, "kept": False, "error": str(exc)})
                print(f"  attempt {attempts}: not started: {exc}", file=sys.stderr, flush=True)
                continue
            while controller.status().state.value == "running" and not leader.finished:
                time.sleep(0.01)
            gate = session.stop_episode()
            row = {"attempt": attempts, "episode_id": episode_id, "gate": gate.figures, "reasons": list(gate.reasons)}
            if gate.ok:
                row["path"] = str(session.save())
            else:
                session.discard()
            row["kept"] = gate.ok
            row["wall_s"] = round(time.perf_counter() - t0, 2)
            rows.append(row)
            verdict = "kept" if gate.ok else "discarded: " + "; ".join(gate.reasons)
            print(f"  episode {len(session.saved)}/{args.episodes} (attempt {attempts}): "
                  f"{gate.figures['duration_s']:.1f} s, {int(gate.figures['frames'])} frames, contact "
                  f"{gate.figures['contact_fraction']:.0%}: {verdict}", file=sys.stderr, flush=True)
    finally:
        leader.disconnect()
        controller.close()
    return {"object": args.object, "out": str(args.out), "saved": [str(p) for p in session.saved],
            "discarded": session.discarded, "attempts": rows, "ok": session.state == "done"}


def run(args: argparse.Namespace) -> int:
    from vitac.runtime.errors import ConfigError

    if args.episodes < 1:
        raise ConfigError("--episodes", args.episodes, "at least 1")
    if args.robot is not None:
        from vitac.runtime.teleop.robot_recording import record_on_robot

        doc = record_on_robot(args)
    else:
        print(f"recording {args.episodes} episode(s) of {args.object} with the simulated operator into {args.out}",
              file=sys.stderr, flush=True)
        doc = _record_sim(args)
    if args.json:
        print(json.dumps(doc, default=float))
    else:
        print(f"{len(doc['saved'])} episode(s) saved in {doc['out']}, {doc['discarded']} discarded")
    return 0 if doc["ok"] else 1
