"""``GET /v1/status``: state, step, predicted completion, contact, speed, manipulability, rates, fault."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends

from vitac.server.deps import get_controller

router = APIRouter(tags=["status"])


@router.get("/status")
def status(controller=Depends(get_controller)) -> dict[str, Any]:
    """The controller's live status (see ``ControllerStatus.to_dict``)."""
    return controller.status().to_dict()
