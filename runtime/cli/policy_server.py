"""``vitac policy-server``: serve an exported ONNX policy to robots over a websocket.

::

    vitac policy-server --model model.onnx [--host 127.0.0.1] [--port 8765] [--token-file F]
                        [--providers tensorrt,cuda,cpu] [--threads N] [--allow-open]

Loads the model (:class:`~vitac.runtime.policy.OnnxPolicy`), prints one line
``policy server listening on ws://HOST:PORT`` on stdout once the port is bound (``--port 0``
picks a free one), and serves until SIGINT/SIGTERM (open connections are closed with code
1001, "going away", which the robot's controller turns into a controlled stop). The token
comes from ``--token-file``, else ``VITAC_POLICY_TOKEN``, else the file named by
``VITAC_POLICY_TOKEN_FILE``; serving beyond loopback without one needs ``--allow-open``.
Protocol and deployment: :mod:`vitac.runtime.remote.protocol`, docs/remote-policy.md.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vitac.runtime.remote.protocol import DEFAULT_PORT

    parser.add_argument("--model", type=Path, required=True, help="exported .onnx policy to serve")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT}; 0 = any)")
    parser.add_argument("--token-file", type=Path, default=None,
                        help="file whose first line is the shared token (else $VITAC_POLICY_TOKEN)")
    parser.add_argument("--providers", default=None,
                        help="onnxruntime providers in order of preference, e.g. cuda,cpu "
                             "(default tensorrt,cuda,cpu with fallback)")
    parser.add_argument("--threads", type=int, default=0, help="onnxruntime intra-op threads (0 = default)")
    parser.add_argument("--allow-open", action="store_true",
                        help="serve beyond loopback without a token (a trusted, isolated network only)")


def run(args: argparse.Namespace) -> int:
    """Load, serve until a signal; returns the exit status."""
    from vitac.runtime.config import build_config
    from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
    from vitac.runtime.remote.auth import resolve_token
    from vitac.runtime.remote.server import PolicyServer

    token = resolve_token(token_file=args.token_file)
    onnx: dict = {"intra_op_threads": args.threads}
    if args.providers:
        onnx["providers"] = [p.strip() for p in args.providers.split(",") if p.strip()]
    policy = OnnxPolicy.load(args.model, build_config(OnnxPolicyConfig, onnx))
    server = PolicyServer(policy, host=args.host, port=args.port, token=token, allow_open=args.allow_open)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    server.start()
    print(f"policy server listening on {server.url}", flush=True)
    print(f"model {args.model} on {policy.providers[0]}; token {'required' if token else 'not required'}",
          file=sys.stderr, flush=True)
    try:
        stop.wait()
    finally:
        server.close()
        print(f"policy server stopped after {server.served} requests ({server.refused} refused handshakes)",
              file=sys.stderr, flush=True)
    return 0
