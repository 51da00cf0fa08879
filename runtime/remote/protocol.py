"""The remote-policy protocol, version :data:`PROTOCOL_VERSION`: one websocket, msgpack messages.

Handshake (HTTP upgrade): the client sends ``Authorization: Bearer <token>`` and
``X-Vitac-Protocol: <version>``. The server refuses, before any message, a missing or wrong
token (HTTP 401) and another protocol version (HTTP 426, its own version in the response's
``X-Vitac-Protocol`` header); the refusal's body says why in one line.

Then, every message one binary frame, a msgpack map (:mod:`~vitac.runtime.remote.msgpack_numpy`):

1. server -> client, once: ``{"type": "hello", "protocol": 1, "metadata": {...}, "server": {...}}``;
   ``metadata`` is the model's ``vitac_metadata`` document (fps, chunk size ``k``, state space,
   state/action names, each camera's size and preprocessing), ``server`` its model file name,
   onnxruntime providers and vitac version.
2. client -> server: ``{"type": "infer", "id": n, "state": float32 (16,), "top": image,
   "tactile": image}``, an image a uint8 ``(H, W, 3)`` array or an encoded one
   (:mod:`~vitac.runtime.remote.image_codec`);
3. server -> client: ``{"type": "result", "id": n, "actions": float32 (k, 16), "completion":
   float32 (k,), "infer_ms": ..., "decode_ms": ...}`` (server-side inference and image-decoding
   time [ms]), or ``{"type": "error", "id": n, "error": "InputError", "message": "..."}`` (a
   bad request; the connection stays open; no traceback crosses the wire).

Versioning: a change to any message's meaning bumps :data:`PROTOCOL_VERSION`; the two sides
check it at the handshake and again in ``hello``.
"""
from __future__ import annotations

from typing import Any

__all__ = ["PROTOCOL_VERSION", "PROTOCOL_HEADER", "AUTH_HEADER", "DEFAULT_PORT", "MAX_MESSAGE_BYTES",
           "hello_message", "result_message", "error_message", "check_type"]

#: The protocol this code speaks.
PROTOCOL_VERSION = 1
#: Handshake header carrying the protocol version (request and refusal response).
PROTOCOL_HEADER = "X-Vitac-Protocol"
#: Handshake header carrying the token (``Bearer <token>``).
AUTH_HEADER = "Authorization"
#: The server's default TCP port.
DEFAULT_PORT = 8765
#: Largest message either side accepts [bytes] (two raw 1080p images fit).
MAX_MESSAGE_BYTES = 16 << 20


def hello_message(metadata: dict[str, Any], server: dict[str, Any]) -> dict[str, Any]:
    """The server's first message: the model's metadata and a description of the server."""
    return {"type": "hello", "protocol": PROTOCOL_VERSION, "metadata": metadata, "server": server}


def result_message(request_id: Any, actions: Any, completion: Any, infer_ms: float, decode_ms: float) -> dict[str, Any]:
    """One chunk: ``actions`` (k, 16), ``completion`` (k,), server-side times [ms]."""
    return {"type": "result", "id": request_id, "actions": actions, "completion": completion,
            "infer_ms": float(infer_ms), "decode_ms": float(decode_ms)}


def error_message(request_id: Any, exc: BaseException) -> dict[str, Any]:
    """A refused request: the error's class name and message (never a traceback)."""
    return {"type": "error", "id": request_id, "error": type(exc).__name__, "message": str(exc)[:1000]}


def check_type(message: dict[str, Any], expected: str) -> str | None:
    """What is wrong with a message's ``type`` (None when it is ``expected``)."""
    got = message.get("type")
    return None if got == expected else f"expected a {expected!r} message, got type {got!r}"
