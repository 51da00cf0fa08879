"""The one ``vitac`` command: a table of sub-commands, each imported lazily.

A sub-command lives in a module exposing ``add_arguments(parser)`` and ``run(args) -> int``.
Only the chosen sub-command's module is imported, so ``vitac serve`` on a runtime-only
install never imports torch, and ``vitac --help`` imports nothing heavy.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

#: exit status after the reader of stdout went away (``vitac episode info F | head``): 128 + SIGPIPE.
EXIT_BROKEN_PIPE = 141


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's last flush cannot raise BrokenPipeError."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass

#: name -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "episode": ("vitac.runtime.cli.episode", "inspect, finalise and list episode files (info, show, recover, list)"),
    "tactile": ("vitac.runtime.cli.tactile", "calibrate a real tactile sensor from no-contact frames, and check it"),
    "dataset": ("vitac.runtime.cli.dataset", "convert episode files to and from LeRobotDataset v3 (export, import)"),
    "label": ("vitac.runtime.cli.label", "write contact and completion labels into episode files"),
    "sim": ("vitac.runtime.sim.cli", "simulator tools (collect demonstrations)"),
    "bench": ("vitac.bench_cli", "run a benchmark (contact, ik, sim, train, inference, control, api, all)"),
    "train": ("vitac.train.cli", "train the ViTac-Tracing policy"),
    "export": ("vitac.export.cli", "export a checkpoint to a self-describing ONNX file"),
    "model": ("vitac.runtime.cli.model", "inspect an exported ONNX model (info)"),
    "trace": ("vitac.runtime.cli.trace", "run one tracing episode (simulator or robot)"),
    "record": ("vitac.runtime.cli.record", "record demonstrations by teleoperation (simulator or robot)"),
    "replay": ("vitac.runtime.cli.replay", "run a policy open-loop on a recorded episode"),
    "eval": ("vitac.runtime.cli.eval", "closed-loop evaluation on the simulator"),
    "report": ("vitac.runtime.cli.report", "outcome table from labelled episode files"),
    "policy-server": ("vitac.runtime.cli.policy_server", "serve an ONNX policy over a websocket to a remote robot"),
    "serve": ("vitac.server.cli", "run the on-robot daemon and its REST API"),
    "robot": ("vitac.server.robot_cli", "read-only bring-up check of a real YuMi (EGM, RWS, grippers)"),
}


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vitac",
        description="ViTac-Tracing: train, export, run and serve a visual-tactile tracing policy.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n" + "\n".join(f"  {n:<13} {h}" for n, (_, h) in COMMANDS.items()),
    )
    parser.add_argument("command", nargs="?", help="one of the commands below")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``vitac`` console script; returns the process exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    verbose = False
    while argv and argv[0] in ("-v", "--verbose"):
        verbose = True
        argv.pop(0)
    if not argv or argv[0] in ("-h", "--help"):
        _top_parser().print_help()
        return 0
    name, rest = argv[0], argv[1:]
    if name == "--version":
        from vitac import __version__

        print(__version__)
        return 0
    if name not in COMMANDS:
        print(f"vitac: unknown command {name!r}; expected one of: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    module_name, help_text = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        print(f"vitac {name}: this install lacks what the command needs ({exc}). "
              f"Training and export need `pip install vitac-tracing[train]`.", file=sys.stderr)
        return 2
    parser = argparse.ArgumentParser(prog=f"vitac {name}", description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    from vitac.runtime.errors import VitacError

    try:
        status = int(module.run(args) or 0)
        sys.stdout.flush()  # inside the try: a reader that left is seen here, not at exit
        return status
    except BrokenPipeError:  # the reader of stdout left (`| head`): stop quietly
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except VitacError as exc:  # a clear message, no traceback
        print(f"vitac {name}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"vitac {name}: interrupted", file=sys.stderr)
        return 130
