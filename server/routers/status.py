"""``GET /v1/status``: state, step, predicted completion, contact, speed, manipulability, rates, fault.

Served on the event loop (no thread-pool hop) and serialised directly: it is the endpoint
dashboards poll, and it shares the process (and the GIL) with the 250 Hz servo loop.
"""
from __future__ import annotations

import json

from fastapi import APIRouter, Depends, Response

from vitac.server.deps import get_controller

router = APIRouter(tags=["status"])


@router.get("/status", response_class=Response,
            responses={200: {"content": {"application/json": {"schema": {"type": "object"}}},
                             "description": "the controller's live status (ControllerStatus.to_dict)"}})
async def status(controller=Depends(get_controller)) -> Response:
    """The controller's live status (see ``ControllerStatus.to_dict``)."""
    return Response(json.dumps(controller.status().to_dict(), default=str), media_type="application/json")
