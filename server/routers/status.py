"""``GET /v1/status``: state, step, predicted completion, contact, speed, manipulability, rates, fault.

Served on the event loop (no thread-pool hop) and serialised directly: it is the endpoint
dashboards poll, and it shares the process (and the GIL) with the 250 Hz servo loop.

``manipulability`` is the Yoshikawa index ``w`` per arm (paper eq. 1); for gauges the body
adds ``manipulability_w_max`` (per arm, the maxima in force in the controller's monitor) and
``manipulability_lambda_w`` (the alert ratio: an arm alerts below ``lambda_w * w_max``).
"""
from __future__ import annotations

import json
import math
from typing import Any

from fastapi import APIRouter, Depends, Response

from vitac.server.deps import get_controller

router = APIRouter(tags=["status"])


def finite(value: Any) -> Any:
    """``value`` with every NaN or infinite float replaced by None (JSON has no NaN: a browser's
    ``JSON.parse`` refuses the whole body; a teleoperation run's completion is NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


@router.get("/status", response_class=Response,
            responses={200: {"content": {"application/json": {"schema": {"type": "object"}}},
                             "description": "the controller's live status (ControllerStatus.to_dict)"}})
async def status(controller=Depends(get_controller)) -> Response:
    """The controller's live status (see ``ControllerStatus.to_dict``)."""
    doc = controller.status().to_dict()
    monitor = getattr(controller, "manipulability", None)
    if monitor is not None and getattr(monitor, "w_max", None) is not None:
        doc["manipulability_w_max"] = {arm: float(w) for arm, w in monitor.w_max.items()}
        doc["manipulability_lambda_w"] = float(monitor.config.lambda_w)
    return Response(json.dumps(finite(doc), default=str, allow_nan=False), media_type="application/json")
