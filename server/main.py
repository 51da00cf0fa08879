"""Build the FastAPI app: routers under ``/v1``, ``/metrics``, the dashboard at ``/``, teleoperation at ``/teleop``.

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
from vitac.server.body_limit import BodyGuardMiddleware
from vitac.server.client_slots import ClientSlots
from vitac.server.config import DaemonConfig
from vitac.server.errors import install_error_handlers
from vitac.server.event_hub import EventHub
from vitac.server.recording import RecordingService
from vitac.server.routers import episodes, events, health, model, recording, robot, status, streams, tracing
from vitac.server.security_headers import SecurityHeadersMiddleware
from vitac.server.view_hub import ViewHub

STATIC = Path(__file__).resolve().parent / "static"
#: the HTML pages: path -> file (each served with the CSP of its own inline script)
PAGES = {"/": STATIC / "index.html", "/teleop": STATIC / "teleop.html"}


def build_app(controller: Any, config: DaemonConfig, token: str | None) -> FastAPI:
    """The REST API around one controller.

    Middleware, outermost first: security headers and the dashboard's Content-Security-Policy
    (:mod:`~vitac.server.security_headers`), request bodies refused unread without the token
    or over the size limit (:mod:`~vitac.server.body_limit`), CORS when configured.
    Streams share no thread pool: events come from an :class:`EventHub` on the event loop,
    views from a :class:`ViewHub` with its own thread, each capped by :class:`ClientSlots`.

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
    api = config.api
    app.state.event_hub = EventHub(controller)
    app.state.view_hub = ViewHub(controller, api.stream_fps)
    app.state.recording = RecordingService(controller, config.teleop, subscribers=(app.state.view_hub.stamps,))
    app.state.sse_slots = ClientSlots("event streams", api.sse_clients_max, api.sse_clients_per_peer,
                                      api.sse_clients_reserved)
    app.state.stream_slots = ClientSlots("camera streams", api.stream_clients_max, api.stream_clients_per_peer)
    if api.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=api.cors_origins,
                           allow_methods=["GET", "POST", "PUT"], allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(BodyGuardMiddleware, guard=app.state.guard, max_body_bytes=api.max_body_bytes,
                       body_timeout_s=api.body_timeout_s)
    app.add_middleware(SecurityHeadersMiddleware, pages=PAGES)
    install_error_handlers(app)
    for r in (health, status, tracing, robot, recording, model, episodes, events, streams):
        app.include_router(r.router, prefix="/v1")
    app.include_router(metrics_router.router)

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(PAGES["/"], media_type="text/html")

    @app.get("/teleop", include_in_schema=False)
    def teleop_page() -> FileResponse:
        """The teleoperation page: camera views, manipulability gauges, alerts, episode counter, buttons."""
        return FileResponse(PAGES["/teleop"], media_type="text/html")

    return app
