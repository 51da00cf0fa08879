"""A real uvicorn server on loopback around a simulated controller, for the server tests."""
from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import httpx

from vitac.runtime.config import build_config
from vitac.server.config import DaemonConfig
from vitac.server.connections import ConnectionLimits
from vitac.server.main import build_app

TOKEN = "test-token-0123456789abcdef"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sim_config(episodes_dir: Path, **overrides) -> DaemonConfig:
    data = {"backend": "sim", "policy": "expert", "episodes_dir": str(episodes_dir),
            "sim": {"object": "cable", "seed": 0, "image_size": 64, "realtime": True},
            "api": {"host": "127.0.0.1", "port": free_port(), "token": TOKEN},
            # API behaviour under test, not real-time performance of a shared CI box
            "controller": {"deadline_fault": False}}
    for key, value in overrides.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    return build_config(DaemonConfig, data)


@dataclasses.dataclass
class Running:
    """A server started by :func:`running_app`."""

    base: str
    controller: object
    app: object
    limits: ConnectionLimits


@contextlib.contextmanager
def running_app(config: DaemonConfig, token: str | None = TOKEN) -> Iterator[Running]:
    """A uvicorn server configured as the daemon's, in a background thread; shut down on exit."""
    from vitac.server.daemon import build_controller, serving_in_thread

    controller = build_controller(config)
    app = build_app(controller, config, token)
    limits = ConnectionLimits(config.api.max_connections, config.api.header_timeout_s)
    serving = contextlib.ExitStack()
    serving.enter_context(serving_in_thread(app, config, limits, timeout_graceful_shutdown=2))
    try:
        yield Running(f"http://127.0.0.1:{config.api.port}", controller, app, limits)
    finally:
        serving.close()
        controller.stop()
        controller.close()


@contextlib.contextmanager
def running_server(config: DaemonConfig, token: str | None = TOKEN) -> Iterator[tuple[str, object]]:
    """(base_url, controller) of a uvicorn server in a background thread; shut down on exit."""
    with running_app(config, token) as running:
        yield running.base, running.controller


def spawn_daemon(port: int, episodes: Path, *extra: str) -> subprocess.Popen:
    """``vitac serve --sim --policy expert`` as a process on ``port`` (JSON logs on its stdout)."""
    env = dict(os.environ, VITAC_API_TOKEN=TOKEN)
    return subprocess.Popen([sys.executable, "-m", "vitac", "serve", "--sim", "--policy", "expert", "--port", str(port),
                             "--episodes-dir", str(episodes), "--json-logs", *extra], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_healthy(client: httpx.Client, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    """Poll ``/v1/health`` until the daemon answers 200; fail if it exits or ``timeout`` [s] passes."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            if client.get("/v1/health").status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert proc.poll() is None and time.monotonic() < deadline, "daemon did not start"
        time.sleep(0.1)


def auth() -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKEN}"}


def wait_state(client: httpx.Client, states: set[str], timeout: float = 60.0) -> dict:
    """Poll /v1/status until its state is one of ``states``; returns the status document."""
    deadline = time.monotonic() + timeout
    doc = {}
    while time.monotonic() < deadline:
        doc = client.get("/v1/status").json()
        if doc["state"] in states:
            return doc
        time.sleep(0.05)
    raise TimeoutError(f"state stayed {doc.get('state')!r}, wanted {states}")
