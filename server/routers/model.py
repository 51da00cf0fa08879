"""``GET /v1/model``: the loaded policy's ONNX metadata."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, HTTPException

from vitac.server.deps import get_controller
from vitac.server.schemas import error_responses

router = APIRouter(tags=["model"])


@router.get("/model", responses=error_responses(404))
def model(controller=Depends(get_controller)) -> dict[str, Any]:
    meta = controller.model_metadata()
    if meta is None:
        raise HTTPException(404, "no model loaded")
    return meta
