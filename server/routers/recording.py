"""Recording demonstrations: ``/v1/recording/start|stop|save|discard`` (token) and ``GET /v1/recording/status``.

Same token rules as tracing: every call that moves the robot or changes files needs the
token; the status does not. Recording and tracing exclude each other (409 with the state).
``stop`` answers the health gate's verdict; ``save`` labels and keeps the episode (409 when
the gate failed, unless ``{"force": true}``); ``discard`` deletes it.
"""
from __future__ import annotations

from fastapi import APIRouter, Body, Depends, Request

from vitac.server.deps import require_token
from vitac.server.schemas import RecordingSaveRequest, RecordingStartRequest, error_responses

router = APIRouter(tags=["recording"], responses=error_responses(409))


def _service(request: Request):
    return request.app.state.recording


@router.post("/recording/start", dependencies=[Depends(require_token)], status_code=202,
             responses=error_responses(400, 401, 403))
def start(body: RecordingStartRequest | None = Body(None), service=Depends(_service)) -> dict:
    """Grasp (pre-trace) and start recording an episode driven by the leader."""
    b = body or RecordingStartRequest()
    return service.start(object=b.object, operator=b.operator, episodes=b.episodes)


@router.post("/recording/stop", dependencies=[Depends(require_token)], responses=error_responses(401, 403))
def stop(service=Depends(_service)) -> dict:
    """End the episode; answers the health gate's verdict (the file waits for save or discard)."""
    return service.stop()


@router.post("/recording/save", dependencies=[Depends(require_token)], responses=error_responses(400, 401, 403))
def save(body: RecordingSaveRequest | None = Body(None), service=Depends(_service)) -> dict:
    """Label and keep the episode under review."""
    return service.save(force=(body or RecordingSaveRequest()).force)


@router.post("/recording/discard", dependencies=[Depends(require_token)], responses=error_responses(401, 403))
def discard(service=Depends(_service)) -> dict:
    """Delete the episode under review (nothing is left behind)."""
    return service.discard()


@router.get("/recording/status")
def status(service=Depends(_service)) -> dict:
    """The session: state, saved / target, the last health gate, the haptic feedback now."""
    return service.status()
