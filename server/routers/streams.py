"""``GET /v1/stream/top.mjpg`` and ``/tactile.mjpg``: live MJPEG views (token required).

The tactile view has the extracted contact point drawn (the controller's
``latest_views()``). ``<img>`` tags cannot send headers, so on these GET streams the
token may also be given as ``?token=`` (nowhere else). Frames come from the shared
:class:`~vitac.server.view_hub.ViewHub` (one encode per view per frame, in its own
thread); open views are capped per client address (429) and in total (503). A part whose
capture time is known carries it as ``X-Frame-Time`` (seconds on the daemon host's
``time.monotonic`` clock; see :mod:`~vitac.server.view_hub`).
"""
from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import StreamingResponse

from vitac.server.client_slots import SlotStreamingResponse, once, peer_of
from vitac.server.deps import get_controller, require_stream_token
from vitac.server.schemas import error_responses
from vitac.server.view_hub import encode_jpeg

__all__ = ["router", "encode_jpeg", "BOUNDARY"]

router = APIRouter(tags=["streams"], dependencies=[Depends(require_stream_token)],
                   responses=error_responses(401, 403, 404, 429, 503))
BOUNDARY = "vitacframe"
#: how long a client waits for a frame before checking for shutdown [s].
WAIT_S = 1.0


def _mjpeg(view: str):
    async def endpoint(request: Request, controller=Depends(get_controller)) -> SlotStreamingResponse:
        state = request.app.state
        hub = state.view_hub
        if not await hub.has_view(view):
            raise HTTPException(404, f"no {view!r} view")
        slot = state.stream_slots.acquire(peer_of(request.scope), trusted=True)
        hub.watch(view)
        cleanup = once(lambda: hub.unwatch(view), slot.release)

        async def frames():
            try:
                seq = 0
                while not state.shutting_down.is_set():
                    frame = await hub.next_frame(view, seq, WAIT_S)
                    if frame is None:
                        continue
                    seq, jpeg, captured = frame
                    stamp = "" if captured is None else f"X-Frame-Time: {captured:.6f}\r\n"
                    yield (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n{stamp}\r\n"
                           .encode() + jpeg + b"\r\n")
            finally:
                cleanup()

        try:
            return SlotStreamingResponse(frames(), cleanup,
                                         media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        except BaseException:
            cleanup()
            raise

    endpoint.__name__ = f"stream_{view}"
    return endpoint


for _view in ("top", "tactile"):
    router.add_api_route(f"/stream/{_view}.mjpg", _mjpeg(_view), methods=["GET"],
                         response_class=StreamingResponse,
                         responses={200: {"content": {"multipart/x-mixed-replace": {}}}})
