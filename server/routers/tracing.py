"""``POST /v1/tracing/start`` and ``/stop``, ``POST /v1/faults/reset`` (token required)."""
from __future__ import annotations

import threading

from fastapi import APIRouter, Body, Depends, Request, status

from vitac.server.deps import get_controller, require_token
from vitac.server.schemas import StartRequest, StartResponse, StateResponse, error_responses

router = APIRouter(tags=["tracing"], dependencies=[Depends(require_token)], responses=error_responses(401, 403))

_start_lock = threading.Lock()  # the controller refuses a second start; this keeps the reply ordered


@router.post("/tracing/start", response_model=StartResponse, status_code=status.HTTP_202_ACCEPTED,
             responses=error_responses(400, 409, 507))
def start(request: Request, body: StartRequest | None = Body(None), controller=Depends(get_controller)) -> StartResponse:
    """Start a trace. No body (or an empty one) means the defaults. 409 with the current state
    when running, when a fault is latched, or when the controller refuses (no tactile
    contact, no model); 507 when the episode file cannot be written (read-only or full disk)."""
    from vitac.runtime.control import TraceParams

    params = TraceParams(**(body or StartRequest()).model_dump())
    with _start_lock:
        episode_id = controller.start(params, subscribers=(request.app.state.view_hub.stamps,))  # views' capture times
    request.app.state.metrics.traces_started.inc()
    return StartResponse(episode_id=episode_id, state=controller.status().state.value)


@router.post("/tracing/stop", response_model=StateResponse, responses=error_responses(409))
def stop(controller=Depends(get_controller)) -> StateResponse:
    """Controlled stop (decelerate to rest, hold the grasp). Idempotent."""
    controller.stop()
    return StateResponse(state=controller.status().state.value)


@router.post("/faults/reset", response_model=StateResponse, responses=error_responses(409))
def reset_fault(controller=Depends(get_controller)) -> StateResponse:
    """Clear a latched fault so a new trace may start."""
    controller.reset_fault()
    return StateResponse(state=controller.status().state.value)
