"""Build the FastAPI app: routers under ``/v1``, ``/metrics``, the dashboard at ``/``.

The app holds no model code: the controller (built by :mod:`vitac.server.daemon`) is the
only handle to the robot.
"""
from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse

from vitac import __version__
from vitac.server import metrics as metrics_router
from vitac.server.auth import TokenGuard
from vitac.server.config import DaemonConfig
from vitac.server.errors import install_error_handlers
from vitac.server.routers import episodes, events, health, model, status, streams, tracing

STATIC = Path(__file__).resolve().parent / "static"


def build_app(controller: Any, config: DaemonConfig, token: str | None) -> FastAPI:
    """The REST API around one controller.

    Args:
        controller: the TracingController.
        config: the daemon config (CORS, stream rate).
        token: the bearer token, or None for an open (loopback-only) API.
    """
    app = FastAPI(title="vitac-tracing daemon", version=__version__,
                  description="Start, stop and watch visual-tactile tracing on the robot.")
    app.state.controller = controller
    app.state.config = config
    app.state.guard = TokenGuard(token)
    app.state.metrics = metrics_router.Metrics(controller)
    app.state.shutting_down = threading.Event()
    if config.api.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=config.api.cors_origins,
                           allow_methods=["GET", "POST", "PUT"], allow_headers=["Authorization", "Content-Type"])
    install_error_handlers(app)
    for r in (health, status, tracing, model, episodes, events, streams):
        app.include_router(r.router, prefix="/v1")
    app.include_router(metrics_router.router)

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    return app
