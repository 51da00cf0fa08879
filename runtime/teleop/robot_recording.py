"""``vitac record --robot robot.yaml``: recording on the robot, driven from the terminal.

Enter starts an episode (a USB foot pedal that types Enter works), Enter stops it; then
``s`` saves (labelled), ``d`` discards, ``r`` discards and records again, ``q`` quits. A
failed health gate prints its reasons; ``s`` then asks to confirm (``y``) before keeping it.
The leader, haptics and settings come from the daemon config's ``teleop:`` section
(:mod:`vitac.runtime.teleop.factory`).
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

__all__ = ["record_on_robot", "drive_session"]


def drive_session(session, ask: Callable[[str], str] = input, say: Callable[[str], None] = print) -> None:
    """Run ``session`` until its target is reached or the operator quits (``ask`` reads a line, ``say`` writes one)."""
    while session.state != "done":
        status = session.status()
        answer = ask(f"[Enter] start episode {status['saved'] + 1}/{status['target']} of {status['object']} "
                     f"(q quits) ").strip().lower()
        if answer == "q":
            return
        session.start_episode()
        ask("recording ... [Enter] stop ")
        gate = session.stop_episode()
        f = gate.figures
        say(f"  {f['duration_s']:.1f} s, {int(f['frames'])} frames at {f['rate_hz']:.1f} Hz, contact "
            f"{f['contact_fraction']:.0%}: " + ("ok" if gate.ok else "FAILED: " + "; ".join(gate.reasons)))
        while session.state == "review":
            choice = ask("  [s]ave, [d]iscard, [r]e-record? ").strip().lower()
            if choice == "s":
                force = not gate.ok and ask("  keep it although the gate failed? [y/N] ").strip().lower() == "y"
                if gate.ok or force:
                    say(f"  saved {session.save(force=force)}")
            elif choice in ("d", "r"):
                session.discard()
                say("  discarded")


def record_on_robot(args: argparse.Namespace) -> dict:
    from vitac.runtime.cli.trace import _DaemonDoc
    from vitac.runtime.config import load_config
    from vitac.runtime.control import build_controller_from_config
    from vitac.runtime.errors import ConfigError
    from vitac.runtime.teleop.factory import build_leader_source
    from vitac.runtime.teleop.recording import RecordingConfig, RecordingSession

    doc = load_config(_DaemonDoc, args.robot).model_dump()
    teleop = doc.get("teleop") or {}
    if not teleop:
        raise ConfigError("teleop", None, "a teleop: section (leader: dynamixel | spacemouse, ...)", args.robot)
    doc["episodes_dir"] = str(args.out)
    controller = build_controller_from_config(doc)
    try:
        source = build_leader_source(teleop, controller)
        defaults = dict(teleop.get("recording") or {})
        defaults.update(object=args.object, episodes=args.episodes, max_duration_s=args.max_duration)
        if args.operator:
            defaults["operator"] = args.operator
        session = RecordingSession(controller, source, RecordingConfig(**defaults))
        try:
            drive_session(session, say=lambda line: print(line, file=sys.stderr, flush=True))
        finally:
            source.leader.disconnect()
            if source.device is not None:
                source.device.close()
    finally:
        controller.close()
    return {"object": args.object, "out": str(args.out), "saved": [str(p) for p in session.saved],
            "discarded": session.discarded, "ok": session.state == "done"}
