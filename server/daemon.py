"""The on-robot daemon: the controller and the API in one process, served by uvicorn.

SIGTERM/SIGINT: new requests stop, open streams end, any running trace gets a controlled
stop (decelerate to rest, grasp held), the episode file is closed, then the process exits 0.
"""
from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import uvicorn

from vitac.runtime.errors import ConfigError
from vitac.runtime.network import is_loopback
from vitac.server.auth import resolve_token
from vitac.server.config import DaemonConfig
from vitac.server.connections import ConnectionLimits, ensure_descriptor_budget, uvicorn_options
from vitac.server.main import build_app

log = logging.getLogger("vitac.server")
#: GIL switch interval of the daemon process [s] (CPython default 0.005).
SWITCH_INTERVAL_S = 0.0005


def check_bind(config: DaemonConfig, token: str | None) -> None:
    """Refuse to bind a non-loopback address without a token.

    Raises:
        ConfigError: ``api.host`` is not loopback and no token is configured.
    """
    if token is None and not is_loopback(config.api.host):
        raise ConfigError("api.host", config.api.host,
                          "binding a non-loopback address needs a token (api.token, api.token_file or VITAC_API_TOKEN)")


def build_controller(config: DaemonConfig) -> Any:
    """The TracingController the config describes (simulator or ABB EGM backend).

    On the simulator with ``policy: onnx`` and no ``model``, the bundled simulator policy
    (``vitac.runtime.assets/sim_policy.onnx``) is loaded when it is shipped.
    """
    from vitac.runtime.assets import ASSETS_DIR
    from vitac.runtime.control import build_controller_from_config

    doc = config.model_dump(mode="python")
    bundled = ASSETS_DIR / "sim_policy.onnx"
    if config.backend == "sim" and config.policy == "onnx" and config.model is None:
        if bundled.is_file():
            doc["model"] = bundled
            log.info("policy: the bundled simulator policy %s", bundled)
        else:
            log.warning("no model given and no bundled policy shipped: start will be refused "
                        "(use --model, --policy expert, or `make sim-model`)")
    return build_controller_from_config(doc)


class _Server(uvicorn.Server):
    """uvicorn.Server that starts a controlled stop as soon as a signal arrives."""

    def __init__(self, config: uvicorn.Config, app: Any, controller: Any):
        super().__init__(config)
        self._app, self._controller = app, controller

    def handle_exit(self, sig: int, frame: Any) -> None:
        if not self._app.state.shutting_down.is_set():
            log.info("signal %s: stopping any trace, then exiting", sig)
            self._app.state.shutting_down.set()
            threading.Thread(target=self._controller.stop, name="signal-stop", daemon=True).start()
        super().handle_exit(sig, frame)
        # uvicorn re-raises captured signals after run() returns, which would kill the
        # process before the controller is closed; we exit 0 ourselves after cleanup.
        if hasattr(self, "_captured_signals"):
            self._captured_signals.clear()


def uvicorn_config(app: Any, config: DaemonConfig, limits: ConnectionLimits, **overrides: Any) -> uvicorn.Config:
    """The uvicorn configuration of the daemon: connections bounded (count, request-head and
    keep-alive timeouts, head size; :mod:`vitac.server.connections`), no access log, and no
    logging setup of uvicorn's own (its records reach the root handler and its repeat limiter)."""
    options: dict[str, Any] = dict(host=config.api.host, port=config.api.port, log_level="warning",
                                   log_config=None, access_log=False, timeout_graceful_shutdown=5,
                                   lifespan="off", **uvicorn_options(config.api, limits))
    options.update(overrides)
    return uvicorn.Config(app, **options)


@contextlib.contextmanager
def serving_in_thread(app: Any, config: DaemonConfig, limits: ConnectionLimits, name: str = "vitac-uvicorn",
                      start_timeout_s: float = 20.0, **overrides: Any) -> Iterator[uvicorn.Server]:
    """``app`` served by uvicorn (configured as :func:`serve` does) on a background thread.

    For the benches and tests that need the daemon's HTTP side in-process. On exit it shuts
    down as the daemon does (streams told first, then the server, then the view hub); the
    controller is the caller's.

    Raises:
        RuntimeError: uvicorn did not start within ``start_timeout_s`` [s].
    """
    server = uvicorn.Server(uvicorn_config(app, config, limits, **overrides))
    thread = threading.Thread(target=server.run, daemon=True, name=name)
    thread.start()
    deadline = time.monotonic() + start_timeout_s
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError(f"uvicorn did not start ({name})")
        time.sleep(0.01)
    try:
        yield server
    finally:
        app.state.shutting_down.set()
        server.should_exit = True
        thread.join(10)
        app.state.view_hub.close()


def serve(config: DaemonConfig, controller: Any | None = None) -> int:
    """Run the daemon until a signal; returns the exit status (0 after a clean shutdown)."""
    token, source = resolve_token(config.api)
    check_bind(config, token)
    ensure_descriptor_budget(config.api.max_connections)
    controller = controller or build_controller(config)
    app = build_app(controller, config, token)
    log.info("vitac daemon on http://%s:%d (auth: %s, backend: %s)", config.api.host, config.api.port,
             source if token else "off (loopback only)", config.backend)
    # The servo thread shares the GIL with request handling: hand it over sooner than
    # CPython's default 5 ms so a burst of requests cannot hold a 4 ms servo period.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    limits = ConnectionLimits(config.api.max_connections, config.api.header_timeout_s)
    server = _Server(uvicorn_config(app, config, limits), app, controller)
    try:
        server.run()
    finally:
        app.state.view_hub.close()
        controller.stop()
        app.state.recording.close()
        controller.close()
        log.info("daemon stopped; episodes in %s", controller.episodes_dir)
    return 0
