"""``GET /metrics``: Prometheus text exposition of the controller's live figures."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CollectorRegistry, Counter, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.exposition import CONTENT_TYPE_LATEST

STATES = ("idle", "running", "stopping", "completed", "stopped", "fault")


def _flatten(prefix: str, value: Any, out: dict[str, float]) -> None:
    if isinstance(value, bool):
        out[prefix] = float(value)
    elif isinstance(value, (int, float)):
        out[prefix] = float(value)
    elif isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}_{k}", v, out)


class _StatusCollector:
    """Gauges read from ``controller.status()`` at scrape time."""

    def __init__(self, controller: Any):
        self._controller = controller

    def collect(self):
        doc = self._controller.status().to_dict()
        state = GaugeMetricFamily("vitac_state", "controller state (1 for the current one)", labels=["state"])
        for s in STATES:
            state.add_metric([s], 1.0 if doc.get("state") == s else 0.0)
        yield state
        numbers: dict[str, float] = {}
        for key in ("step", "time_s", "completion", "tcp_speed_mps", "manipulability", "rates", "latencies", "contact"):
            if key in doc and doc[key] is not None:
                _flatten(f"vitac_{key}", doc[key], numbers)
        for name, value in sorted(numbers.items()):
            g = GaugeMetricFamily(name, f"controller status field {name[6:]}")
            g.add_metric([], value)
            yield g


class Metrics:
    """The daemon's registry: status gauges plus request counters."""

    def __init__(self, controller: Any):
        self.registry = CollectorRegistry()
        self.registry.register(_StatusCollector(controller))
        self.traces_started = Counter("vitac_traces_started", "traces started over the API", registry=self.registry)


router = APIRouter(tags=["metrics"])


@router.get("/metrics", response_class=Response, responses={200: {"content": {"text/plain": {}}}})
def metrics(request: Request) -> Response:
    return Response(generate_latest(request.app.state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
