"""``GET /v1/events``: the controller's event stream as server-sent events."""
from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, Depends, Request
from fastapi.responses import StreamingResponse

from vitac.server.deps import get_controller

router = APIRouter(tags=["events"])
HEARTBEAT_S = 10.0


@router.get("/events", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}}, "description": "SSE stream"}})
async def events(request: Request, controller=Depends(get_controller)) -> StreamingResponse:
    """``event: <kind>`` / ``data: <json>`` per controller event; a comment line every 10 s."""
    subscription = controller.subscribe()

    async def stream():
        try:
            yield ": connected\n\n"
            idle = 0.0
            while not await request.is_disconnected() and not request.app.state.shutting_down.is_set():
                event = await asyncio.to_thread(subscription.get, 0.5)
                if event is None:
                    idle += 0.5
                    if idle >= HEARTBEAT_S:
                        idle = 0.0
                        yield ": heartbeat\n\n"
                    continue
                idle = 0.0
                doc = {"time": event.time, "kind": event.kind, "data": event.data}
                yield f"event: {event.kind}\ndata: {json.dumps(doc, default=str)}\n\n"
        finally:
            subscription.close()

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
