"""``GET /v1/health``: liveness, version, controller state (no auth)."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Request

from vitac import __version__
from vitac.server.deps import get_controller
from vitac.server.schemas import HealthResponse

router = APIRouter(tags=["health"])


@router.get("/health", response_model=HealthResponse)
def health(request: Request, controller=Depends(get_controller)) -> HealthResponse:
    return HealthResponse(status="ok", version=__version__, state=controller.status().state.value,
                          auth=request.app.state.guard.enabled)
