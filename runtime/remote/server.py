"""The policy server: an exported ONNX policy answering chunk requests over a websocket.

``vitac policy-server --model model.onnx`` runs one :class:`PolicyServer` on the workstation
with the GPU (the paper ran its policy on a desktop, not on the robot's computer); the robot
points its controller at ``ws://host:port`` (:class:`~vitac.runtime.remote.remote_policy.RemotePolicy`).
The messages are :mod:`~vitac.runtime.remote.protocol`'s: the model's metadata on connect,
then one request -> one chunk.

Why a websocket with msgpack-coded numpy arrays, and not gRPC (LeRobot's async inference):
no schema to compile and no generated code to keep in step on the robot (the metadata
document already says what the arrays are), one TCP port, a handshake that carries the token
and the protocol version, and the same choice as openpi's policy server, so labs that serve
pi0 this way already run the network side. One message each way per chunk at 30 Hz / ``k``
needs none of gRPC's streaming machinery.

Serving: an asyncio ``websockets`` server on its own thread and event loop; inference runs
in a worker thread (``asyncio.to_thread``) under one lock, so several clients may connect
(the dashboard's robot and a replay bench) but the model runs one request at a time and the
event loop keeps answering pings while it does. A refused handshake (missing/wrong token,
other protocol version) is logged with the peer's address and answered with an HTTP status
and a one-line reason; a bad request is answered with an ``error`` message; neither stops
the server. It binds to loopback unless told otherwise, and refuses a non-loopback address
without a token.
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any

import numpy as np

from vitac.runtime.errors import ConfigError, InputError, VitacError, describe_array
from vitac.runtime.network import is_loopback
from vitac.runtime.remote.auth import token_matches
from vitac.runtime.remote.image_codec import decode_image
from vitac.runtime.remote.msgpack_numpy import WireFormatError, packb, unpackb
from vitac.runtime.remote.protocol import (AUTH_HEADER, DEFAULT_PORT, MAX_MESSAGE_BYTES, PROTOCOL_HEADER,
                                           PROTOCOL_VERSION, check_type, error_message, hello_message,
                                           result_message)

__all__ = ["PolicyServer", "is_loopback"]

_log = logging.getLogger(__name__)




class PolicyServer:
    """Serve one policy (an :class:`~vitac.runtime.policy.OnnxPolicy`) to websocket clients.

    Args:
        policy: the loaded policy; it must have ``metadata`` (the ``vitac_metadata`` document).
        host: address to bind (default loopback).
        port: TCP port (0 = any free one; :attr:`port` says which).
        token: the shared secret clients must send (None = no authentication, loopback only).
        allow_open: allow ``token=None`` on a non-loopback address (a trusted network only).

    Attributes:
        port: the bound port (after :meth:`start`).
        served: requests answered with a chunk.
        refused: handshakes refused (token or protocol version).

    Raises:
        ConfigError: no token on a non-loopback address without ``allow_open``.
    """

    def __init__(self, policy: Any, host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None,
                 allow_open: bool = False):
        if not isinstance(getattr(policy, "metadata", None), dict):
            raise ConfigError("policy", type(policy).__name__, "a policy with a metadata document (OnnxPolicy)")
        if token is None and not is_loopback(host) and not allow_open:
            raise ConfigError("host", host, "a token (--token-file or VITAC_POLICY_TOKEN) to serve beyond "
                                            "loopback; anyone who reaches the port could drive the robot")
        self.policy, self.host, self.port, self.token = policy, host, int(port), token
        self.served = 0
        self.refused = 0
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        from vitac import __version__

        path = getattr(policy, "path", None)
        self._hello = packb(hello_message(policy.metadata, {
            "model": getattr(path, "name", None), "providers": list(getattr(policy, "providers", []) or []),
            "vitac": __version__}))

    @property
    def url(self) -> str:
        """``ws://host:port`` of the server (after :meth:`start`)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # ----------------------------------------------------------------- lifecycle
    def start(self, timeout_s: float = 10.0) -> "PolicyServer":
        """Serve on a background thread; return once the port is bound.

        Raises:
            ConfigError: the address cannot be bound (in use, not local).
        """
        if self._thread is not None:
            return self  # already serving (``with server.start():``)
        self._thread = threading.Thread(target=self._run, name="vitac-policy-server", daemon=True)
        self._thread.start()
        self._ready.wait(timeout_s)
        if self._error is not None:
            raise ConfigError("port", f"{self.host}:{self.port}", f"cannot serve there: {self._error}")
        if not self._ready.is_set():
            raise ConfigError("port", f"{self.host}:{self.port}", f"server did not start within {timeout_s} s")
        return self

    def serve_forever(self) -> None:
        """Serve in the calling thread until :meth:`close` (from another thread or a signal handler)."""
        self._run()
        if self._error is not None:
            raise ConfigError("port", f"{self.host}:{self.port}", f"cannot serve there: {self._error}")

    def close(self) -> None:
        """Stop serving; open connections are closed with code 1001 (going away). Idempotent."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(lambda: stop.done() or stop.set_result(None))
            except RuntimeError:  # the loop closed meanwhile
                pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)

    def __enter__(self) -> "PolicyServer":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except OSError as exc:
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        from websockets.asyncio.server import serve

        self._loop = asyncio.get_running_loop()
        self._stop = self._loop.create_future()
        async with serve(self._handler, self.host, self.port, process_request=self._process_request,
                         compression=None, max_size=MAX_MESSAGE_BYTES, logger=_log) as server:
            self.port = int(server.sockets[0].getsockname()[1])
            _log.info("policy server on %s (protocol %d, %s)", self.url, PROTOCOL_VERSION,
                      "token required" if self.token else "no token")
            self._ready.set()
            await self._stop

    # ----------------------------------------------------------------- handshake
    def _process_request(self, connection: Any, request: Any) -> Any:
        """Refuse a missing/wrong token (401) or another protocol version (426) before the upgrade."""
        peer = connection.remote_address
        if self.token is not None:
            header = request.headers.get(AUTH_HEADER)
            if not token_matches(self.token, header):
                reason = "missing token" if not header else "wrong token"
                self.refused += 1
                _log.warning("refused %s: %s", peer, reason)
                return connection.respond(401, f"{reason}: send the server's token as "
                                               f"'{AUTH_HEADER}: Bearer <token>'\n")
        version = request.headers.get(PROTOCOL_HEADER)
        if version != str(PROTOCOL_VERSION):
            self.refused += 1
            _log.warning("refused %s: protocol %r, this server speaks %d", peer, version, PROTOCOL_VERSION)
            response = connection.respond(426, f"protocol mismatch: this server speaks vitac-remote/"
                                               f"{PROTOCOL_VERSION}, the client sent {version!r}\n")
            response.headers[PROTOCOL_HEADER] = str(PROTOCOL_VERSION)
            return response
        return None

    # ----------------------------------------------------------------- messages
    async def _handler(self, connection: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        peer = connection.remote_address
        _log.info("client %s connected", peer)
        try:
            await connection.send(self._hello)
            async for data in connection:
                request_id = None
                try:
                    if isinstance(data, str):
                        raise WireFormatError("text frame; messages are binary msgpack")
                    message = unpackb(data)
                    request_id = message.get("id")
                    reply = await asyncio.to_thread(self._infer, message)
                except (VitacError, WireFormatError) as exc:
                    _log.warning("client %s: bad request: %s", peer, exc)
                    reply = error_message(request_id, exc)
                except Exception as exc:  # noqa: BLE001 - answered, logged, the server stays up
                    _log.exception("client %s: inference failed", peer)
                    reply = error_message(request_id, exc)
                await connection.send(packb(reply))
        except ConnectionClosed:
            pass
        _log.info("client %s disconnected", peer)

    def _infer(self, message: dict[str, Any]) -> dict[str, Any]:
        """Decode a request, run the policy, build the result (worker thread)."""
        problem = check_type(message, "infer")
        if problem is not None:
            raise InputError("type", "'infer'", repr(message.get("type")))
        t0 = time.perf_counter()
        state = message.get("state")
        if not isinstance(state, np.ndarray):
            raise InputError("state", "a float32 (16,) array", describe_array(state))
        top = decode_image(message.get("top"), "top")
        tactile = decode_image(message.get("tactile"), "tactile")
        t1 = time.perf_counter()
        with self._lock:
            out = self.policy.predict(state, top, tactile)
        t2 = time.perf_counter()
        self.served += 1
        return result_message(message.get("id"), np.asarray(out.actions, np.float32),
                              np.asarray(out.completion, np.float32), (t2 - t1) * 1e3, (t1 - t0) * 1e3)
