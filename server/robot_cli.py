"""``vitac robot check|home|park|prepare --config robot.yaml``: a lab's first bring-up, line by line.

``home``, ``park`` and ``prepare`` (the pre-trace sequence) build the controller from the
daemon config, run the motion (slow, collision-checked; Ctrl-C brakes it) and print its
step-by-step report; exit 0 when every step succeeded, 1 otherwise. ``check`` is read-only:

Each line is ok or says why not: (1) the config loads (the loader of ``vitac serve
--check-config``: :func:`vitac.runtime.config.load_config` of the daemon config, then
:func:`vitac.server.cli.check_sections`), (2) each EGM channel (port bound, feedback within
``--timeout-s``, motors / RAPID / MCI state and convergence as EGM reports them, joints in
degrees against the URDF limits), (3) RWS (reachable with Digest auth, operating mode,
motors, RAPID execution), (4) each gripper's ``gripper_target`` variable and opening. The
checks are :mod:`vitac.runtime.robots.robot_check`: they **never move the robot** (no EGM
command is sent, RWS is only read).

Exit status: 0 all ok, 1 a check failed, 2 the config is bad (or not an ``egm`` backend).
It lives in ``server/`` because the loader does (``runtime`` may not import ``server``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vitac.runtime.config import build_config, load_config
from vitac.runtime.errors import ConfigError
from vitac.runtime.spaces import ARMS
from vitac.server.cli import check_sections
from vitac.server.config import DaemonConfig

__all__ = ["add_arguments", "run", "load_robot_config", "report_text"]

#: keys of ``robot:`` that are not EgmConfig fields (as ``check_sections`` strips them).
_NOT_EGM = ("cameras", "object", "object_kind")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    check = sub.add_parser("check", help="read-only bring-up check of EGM, RWS and the grippers (never moves)")
    check.add_argument("--config", type=Path, required=True, help="robot.yaml (see deploy/robot.example.yaml)")
    check.add_argument("--json", action="store_true", help="one JSON document on stdout")
    check.add_argument("--timeout-s", type=float, default=3.0,
                       help="how long to wait for each arm's EGM feedback [s] (default 3)")
    for name, what in (("home", "move both arms to the home posture"), ("park", "move both arms to the park posture"),
                       ("prepare", "the pre-trace sequence: open, move to the start posture, reference, close, "
                                   "confirm contact")):
        motion = sub.add_parser(name, help=f"{what} (slow, collision-checked)")
        motion.add_argument("--config", type=Path, required=True, help="daemon config (robot.yaml, or a sim one)")
        motion.add_argument("--json", action="store_true", help="one JSON document on stdout")


def load_robot_config(path: Path):
    """The ``robot:`` section of ``path`` as an EgmConfig, validated as ``vitac serve --check-config`` does.

    Raises:
        ConfigError: a bad file or field, or a backend other than ``egm``.
    """
    from vitac.runtime.robots.egm import EgmConfig

    config = load_config(DaemonConfig, path)
    check_sections(config, path)
    if config.backend != "egm":
        raise ConfigError("backend", config.backend, "a robot check needs backend 'egm'", path)
    robot = {k: v for k, v in config.robot.items() if k not in _NOT_EGM}
    egm = build_config(EgmConfig, robot, path)
    if set(egm.ports) != set(ARMS):  # EgmRobot refuses this at start-up; EgmConfig alone lets it pass
        raise ConfigError("robot.ports", dict(egm.ports), f"one UDP port for each arm {list(ARMS)}", path)
    return egm


def report_text(lines: list[dict]) -> str:
    """One line per check: ``ok``/``FAIL``/``skip``, its name, the detail."""
    width = max(len(line["name"]) for line in lines)
    mark = {"ok": "ok  ", "fail": "FAIL", "skip": "skip"}
    return "\n".join(f"{mark[line['status']]} {line['name']:<{width}}  {line['detail']}" for line in lines)


def _emit(args: argparse.Namespace, lines: list[dict]) -> None:
    ok = all(line["status"] != "fail" for line in lines)
    if args.json:
        print(json.dumps({"config": str(args.config), "ok": ok, "checks": lines}))
    else:
        print(report_text(lines))
        failed = sum(line["status"] == "fail" for line in lines)
        print("all ok" if ok else f"{failed} check(s) failed")


def _motion(args: argparse.Namespace) -> int:
    from vitac.runtime.control import build_controller_from_config

    try:
        config = load_config(DaemonConfig, args.config)
        check_sections(config, args.config)
    except ConfigError as exc:
        print(f"vitac robot {args.action}: {exc}", file=sys.stderr)
        return 2
    controller = build_controller_from_config(config.model_dump())
    try:
        try:
            report = controller.prepare() if args.action == "prepare" else controller.move(args.action)
        except KeyboardInterrupt:  # the motion thread is this one: the stop flag brakes on the next tick
            controller.stop()
            raise
    finally:
        controller.close()
    print(json.dumps(report.to_dict(), default=float) if args.json else report.format())
    return 0 if report.ok else 1


def run(args: argparse.Namespace) -> int:
    if args.action != "check":
        return _motion(args)
    if args.timeout_s <= 0:
        print(f"vitac robot check: error: --timeout-s must be > 0 (got {args.timeout_s})", file=sys.stderr)
        return 2
    try:
        egm = load_robot_config(args.config)
    except ConfigError as exc:
        _emit(args, [{"name": "config", "status": "fail", "detail": str(exc), "data": {"field": exc.field}}])
        return 2
    from vitac.runtime.kinematics import YumiKinematics
    from vitac.runtime.robots.robot_check import run_checks

    kin = YumiKinematics()
    lines = [{"name": "config", "status": "ok", "detail": f"{args.config} loads (backend egm)", "data": {}}]
    lines += [line.as_dict() for line in run_checks(egm, kin.lower, kin.upper, args.timeout_s)]
    _emit(args, lines)
    return 0 if all(line["status"] != "fail" for line in lines) else 1
