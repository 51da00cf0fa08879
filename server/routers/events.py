"""``GET /v1/events``: the controller's event stream as server-sent events.

No token is needed, by decision: the events (state changes with the stop reason or fault
text, the episode id and file of a finished run, per-step telemetry) are what an anonymous
observer already reads from ``GET /v1/status`` and ``GET /v1/episodes``; nothing here moves
the robot or shows a camera. What an anonymous peer could cost is bounded instead: streams
per client address and in total are capped (429 / 503), and a share of the total is kept
for clients that give the token (``Authorization``, or ``?token=`` since ``EventSource``
cannot set headers), so anonymous observers cannot take every slot. The stream is served
on the event loop (:mod:`vitac.server.event_hub`): it holds no thread.
"""
from __future__ import annotations

import json
import time

from fastapi import APIRouter, Depends, Request
from fastapi.responses import StreamingResponse

from vitac.server.client_slots import SlotStreamingResponse, once, peer_of
from vitac.server.deps import get_controller
from vitac.server.schemas import error_responses

router = APIRouter(tags=["events"])
HEARTBEAT_S = 10.0
#: how long a client waits for an event before checking for shutdown [s].
WAIT_S = 1.0


@router.get("/events", response_class=StreamingResponse, responses={
    200: {"content": {"text/event-stream": {}}, "description": "SSE stream"},
    **error_responses(401, 403, 429, 503)})
async def events(request: Request, controller=Depends(get_controller)) -> SlotStreamingResponse:
    """``event: <kind>`` / ``data: <json>`` per controller event; a comment line every 10 s."""
    state = request.app.state
    trusted = not state.guard.enabled  # an open (loopback-only) API trusts every client
    if state.guard.enabled and ("authorization" in request.headers or "token" in request.query_params):
        state.guard(request, allow_query=True)  # a token given must be the right one (else 401/403)
        trusted = True
    slot = state.sse_slots.acquire(peer_of(request.scope), trusted=trusted)
    client = state.event_hub.join()
    cleanup = once(lambda: state.event_hub.leave(client), slot.release)

    async def stream():
        try:
            yield ": connected\n\n"
            last = time.monotonic()
            while not state.shutting_down.is_set():
                event = await client.get(WAIT_S)
                if event is None:
                    if time.monotonic() - last >= HEARTBEAT_S:
                        last = time.monotonic()
                        yield ": heartbeat\n\n"
                    continue
                last = time.monotonic()
                doc = {"time": event.time, "kind": event.kind, "data": event.data}
                yield f"event: {event.kind}\ndata: {json.dumps(doc, default=str)}\n\n"
        finally:
            cleanup()

    try:
        return SlotStreamingResponse(stream(), cleanup, media_type="text/event-stream",
                                     headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
    except BaseException:
        cleanup()
        raise
