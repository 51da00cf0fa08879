"""``GET /v1/model``: the loaded policy's ONNX metadata."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, HTTPException

from vitac.server.deps import get_controller

router = APIRouter(tags=["model"])


@router.get("/model", responses={404: {"description": "no model loaded"}})
def model(controller=Depends(get_controller)) -> dict[str, Any]:
    meta = controller.model_metadata()
    if meta is None:
        raise HTTPException(404, "no model loaded")
    return meta
