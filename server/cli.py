"""``vitac serve``: the on-robot daemon (``--sim`` for the embedded simulator).

``--rerun URL`` streams every trace live to a running Rerun viewer, ``--rerun-save FILE.rrd``
saves it (written atomically when the daemon stops): a
:class:`~vitac.runtime.viewer.live.LiveRerunLogger` watching every run of the controller
(docs/viewer.md; the ``viewer`` extra).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from vitac.runtime.config import build_config, load_config
from vitac.server.config import DaemonConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", type=Path, help="robot.yaml (see deploy/robot.example.yaml)")
    src.add_argument("--sim", action="store_true", help="embedded default: simulated YuMi, object and sensors")
    src.add_argument("--check-config", type=Path, metavar="FILE", help="validate a config file and exit")
    parser.add_argument("--host", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="TCP port (default 8080)")
    parser.add_argument("--model", type=Path, help="exported ONNX policy (default: the bundled sim policy)")
    parser.add_argument("--policy", choices=["onnx", "expert"], help="'expert': the sim's scripted expert")
    parser.add_argument("--object", help="sim object preset (default cable)")
    parser.add_argument("--episodes-dir", type=Path, help="where runs are recorded")
    parser.add_argument("--json-logs", action="store_true", help="JSON lines on stderr")
    live = parser.add_mutually_exclusive_group()
    live.add_argument("--rerun", metavar="URL", help="stream every trace live to a Rerun viewer "
                      "(e.g. rerun+http://127.0.0.1:9876/proxy)")
    live.add_argument("--rerun-save", type=Path, metavar="FILE", help="save every trace to this .rrd "
                      "(written when the daemon stops)")


def config_from_args(args: argparse.Namespace) -> DaemonConfig:
    """The daemon config: the file (or the sim default) with command-line overrides applied."""
    config = load_config(DaemonConfig, args.config) if args.config else build_config(DaemonConfig, {})
    data = config.model_dump(mode="python")
    if args.sim:
        data["backend"] = "sim"
        # A laptop or CI box is no real-time system: on the simulator, missed servo deadlines
        # are counted and reported (status, events) but do not fault the run. A robot config
        # keeps them as faults (ControllerConfig.deadline_fault defaults to true).
        if not args.config:
            data["controller"].setdefault("deadline_fault", False)
    for key, value in (("model", args.model), ("policy", args.policy), ("episodes_dir", args.episodes_dir)):
        if value is not None:
            data[key] = value
    if args.host is not None:
        data["api"]["host"] = args.host
    if args.port is not None:
        data["api"]["port"] = args.port
    if args.object is not None:
        data["sim"]["object"] = args.object
    if args.json_logs:
        data["logging"]["json_lines"] = True
    return build_config(DaemonConfig, data, args.config)


def check_sections(config: DaemonConfig, file: Path | None = None) -> None:
    """Validate what the daemon would only see at start-up: the controller and robot
    sections against their own models, that the model file exists and that the episodes
    directory is not a file (nor under one).

    Raises:
        ConfigError: naming the field (``controller.max_tcp_speed_mps``, ``robot.ports``, ``model``,
            ``episodes_dir``).
    """
    from vitac.runtime.control import ControllerConfig
    from vitac.runtime.errors import ConfigError

    def nested(section: str, model: type, data: dict) -> None:
        try:
            build_config(model, data, file)
        except ConfigError as exc:
            raise ConfigError(f"{section}.{exc.field}", exc.value, exc.reason, file) from None

    nested("controller", ControllerConfig, dict(config.controller))
    teleop = dict(config.teleop)
    if teleop:
        from vitac.runtime.teleop.recording import RecordingConfig
        from vitac.runtime.teleop.teleop_config import TeleopConfig

        nested("teleop.settings", TeleopConfig, dict(teleop.get("settings") or {}))
        nested("teleop.recording", RecordingConfig, dict(teleop.get("recording") or {}))
        leader = teleop.get("leader", "sim" if config.backend == "sim" else None)
        if leader not in ("sim", "dynamixel", "spacemouse") or (leader == "sim" and config.backend != "sim"):
            raise ConfigError("teleop.leader", leader, "sim (simulator only), dynamixel or spacemouse", file)
    if config.backend == "egm":
        from vitac.runtime.robots.egm import EgmConfig

        robot = {k: v for k, v in config.robot.items() if k not in ("cameras", "object", "object_kind")}
        nested("robot", EgmConfig, robot)
        cams = config.robot.get("cameras") or {}
        if set(cams) != {"top", "tactile"}:
            raise ConfigError("robot.cameras", sorted(cams), "expected 'top' and 'tactile' entries", file)
        calibration = (cams.get("tactile") or {}).get("calibration")
        if calibration:
            from vitac.runtime.contact.calibration import SensorCalibration

            try:
                SensorCalibration.load(calibration)
            except ConfigError as exc:
                raise ConfigError("robot.cameras.tactile.calibration", calibration, exc.reason, file) from None
    from vitac.runtime.remote.address import is_remote_model

    if config.model is not None and not is_remote_model(config.model) and not Path(config.model).is_file():
        raise ConfigError("model", str(config.model), "model file does not exist", file)
    from vitac.runtime.episode.files import check_episodes_dir

    check_episodes_dir(config.episodes_dir, create=False, file=file)  # a file (or under one): refused


def run(args: argparse.Namespace) -> int:
    if args.check_config is not None:
        config = load_config(DaemonConfig, args.check_config)
        from vitac.server.auth import resolve_token
        from vitac.server.daemon import check_bind

        token, _ = resolve_token(config.api)
        check_bind(config, token)
        check_sections(config, args.check_config)
        print(f"{args.check_config}: ok (backend {config.backend}, api {config.api.host}:{config.api.port})")
        return 0
    config = config_from_args(args)
    from vitac.runtime.episode.files import check_episodes_dir

    check_episodes_dir(config.episodes_dir, file=args.config)  # created here; a file is a clear ConfigError
    from vitac.server.logs import configure_logging
    from vitac.server.daemon import serve

    configure_logging(config.logging.json_lines, config.logging.level)
    if getattr(args, "rerun", None) is None and getattr(args, "rerun_save", None) is None:
        return serve(config)
    return _serve_with_rerun(config, args.rerun, args.rerun_save)


def _serve_with_rerun(config: DaemonConfig, url: str | None, save: Path | None) -> int:
    """:func:`~vitac.server.daemon.serve` with a live Rerun logger on every run; the recording
    is closed (the ``.rrd`` renamed to its final name) after the controller has stopped."""
    import logging

    from vitac.runtime.viewer.live import LiveRerunLogger
    from vitac.runtime.viewer.sdk import RecordingSink
    from vitac.server.daemon import build_controller, serve

    sink = RecordingSink(save=save, connect=url, name="vitac serve")  # a missing SDK or viewer: before start-up
    try:
        controller = build_controller(config)
        logger = LiveRerunLogger.attach(controller, sink)
    except BaseException:
        sink.abandon()
        raise
    try:
        return serve(config, controller)
    finally:
        out = logger.close()
        logging.getLogger("vitac.server").info("rerun: %d steps logged (%d dropped, %d without images) to %s",
                                               logger.logged, logger.dropped, logger.images_skipped,
                                               out or sink.target)


