"""Bring-up motions: ``POST /v1/robot/home``, ``/v1/robot/park``, ``/v1/robot/prepare`` (token required).

Each call blocks until the motion has ended (a few seconds at the bring-up speed) and answers
the step-by-step report (:class:`~vitac.runtime.control.bringup.BringUpReport`): 200 when every
step succeeded, 409 when the controller refused (a trace or another motion running, a fault
latched), 422 when a step failed (a move refused by the collision check, no contact after
closing), with the report in the body. ``POST /v1/tracing/stop`` brakes a running motion.
``prepare`` is the pre-trace sequence; ``POST /v1/tracing/start`` with ``{"pretrace": true}``
runs it and then the trace.
"""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse

from vitac.server.deps import get_controller, require_token
from vitac.server.schemas import error_responses

router = APIRouter(tags=["robot"], dependencies=[Depends(require_token)], responses=error_responses(401, 403, 409))


def _reply(report) -> JSONResponse:
    doc: dict[str, Any] = report.to_dict()
    return JSONResponse(doc, status_code=200 if report.ok else 422)


@router.post("/robot/home")
def home(controller=Depends(get_controller)) -> JSONResponse:
    """Move both arms to the home posture (slow, collision-checked)."""
    return _reply(controller.move("home"))


@router.post("/robot/park")
def park(controller=Depends(get_controller)) -> JSONResponse:
    """Move both arms to the park posture (slow, collision-checked)."""
    return _reply(controller.move("park"))


@router.post("/robot/prepare")
def prepare(controller=Depends(get_controller)) -> JSONResponse:
    """The pre-trace sequence: open, move to the start posture, tactile reference, close, confirm contact."""
    return _reply(controller.prepare())
