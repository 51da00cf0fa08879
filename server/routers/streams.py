"""``GET /v1/stream/top.mjpg`` and ``/tactile.mjpg``: live MJPEG views (token required).

The tactile view has the extracted contact point drawn (the controller's
``latest_views()``). ``<img>`` tags cannot send headers, so the token may also be given
as ``?token=``.
"""
from __future__ import annotations

import asyncio

import cv2
import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import StreamingResponse

from vitac.server.deps import get_controller, require_token
from vitac.server.schemas import error_responses

router = APIRouter(tags=["streams"], dependencies=[Depends(require_token)], responses=error_responses(401, 403, 404))
BOUNDARY = "vitacframe"


def encode_jpeg(rgb: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of an RGB uint8 image."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def _mjpeg(view: str):
    async def endpoint(request: Request, controller=Depends(get_controller)) -> StreamingResponse:
        if view not in controller.latest_views():
            raise HTTPException(404, f"no {view!r} view")
        period = 1.0 / request.app.state.config.api.stream_fps

        async def frames():
            while not await request.is_disconnected() and not request.app.state.shutting_down.is_set():
                image = controller.latest_views().get(view)
                if image is not None:
                    jpeg = await asyncio.to_thread(encode_jpeg, image)
                    yield (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                           .encode() + jpeg + b"\r\n")
                await asyncio.sleep(period)

        return StreamingResponse(frames(), media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}")

    endpoint.__name__ = f"stream_{view}"
    return endpoint


for _view in ("top", "tactile"):
    router.add_api_route(f"/stream/{_view}.mjpg", _mjpeg(_view), methods=["GET"],
                         response_class=StreamingResponse,
                         responses={200: {"content": {"multipart/x-mixed-replace": {}}}})
