"""The robot side of remote inference: a :class:`~vitac.runtime.policy_base.Policy` whose
``predict`` is one round trip to a :class:`~vitac.runtime.remote.server.PolicyServer`.

:class:`RemotePolicy` exposes what the controller reads from an
:class:`~vitac.runtime.policy.OnnxPolicy` (``metadata``, ``model_metadata``, ``preprocessing``,
``image_shapes``, ``state_names``, ``action_names``, ``state_space``, ``chunk_size``, ``fps``),
all built from the metadata document the server sends on connect, with the same validation
(:class:`~vitac.runtime.model_metadata.ModelMetadata`), so the robot crops and resizes exactly
as training did and sends only the model's input size. To the controller it is one more
policy: the async runner's inference thread calls ``predict``, and its latency compensation
(chunks start at their capture step, actions whose time passed are skipped;
:mod:`vitac.runtime.control.chunk_runner`) covers the whole round trip, since that is what it
measures.

Failure: every way the server can fail (refused handshake, protocol mismatch, connect or
request timeout, connection closed or reset, an ``error`` reply) raises
:class:`~vitac.runtime.remote.errors.RemotePolicyError` naming the server; inside a trace that
is the controller's ``policy_error`` fault: a controlled stop (Ruckig to rest, grasp held) with
the reason recorded in the episode. Nothing retries a request. After a failure, or when the
connection closed between calls (a restart between traces, a crash), the next ``predict``
connects once afresh within ``min(connect_timeout_s, request_timeout_s)``; if that fails it
raises "the server went away (connection closed, ...); reconnecting failed: ...", and a
server now serving another model (different metadata) is refused.
"""
from __future__ import annotations

import functools
import itertools
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, field_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import ConfigError, InputError, describe_array
from vitac.runtime.model_metadata import CAMERA_NAMES, ModelMetadata
from vitac.runtime.policy_base import Policy, PolicyOutput
from vitac.runtime.remote.auth import resolve_token
from vitac.runtime.remote.errors import ProtocolMismatchError, RemotePolicyError, RemoteRefusedError
from vitac.runtime.remote.image_codec import ImageCodec, encode_image
from vitac.runtime.remote.msgpack_numpy import WireFormatError, packb, unpackb
from vitac.runtime.remote.protocol import (AUTH_HEADER, MAX_MESSAGE_BYTES, PROTOCOL_HEADER, PROTOCOL_VERSION,
                                           check_type)
from vitac.runtime.spaces import STATE_DIM

__all__ = ["RemotePolicyConfig", "RemotePolicy"]

_log = logging.getLogger(__name__)


class RemotePolicyConfig(ConfigModel):
    """How the robot talks to a policy server.

    Attributes:
        url: the server, ``ws://host:port``.
        token: the shared secret (prefer ``token_file`` or ``VITAC_POLICY_TOKEN``: a config
            file with the secret in it gets copied around).
        token_file: file holding the token (first line).
        image_codec: ``raw`` (exact; loopback, wired LAN), ``jpeg`` (small, lossy) or ``png``
            (lossless, slower) (:mod:`~vitac.runtime.remote.image_codec`).
        jpeg_quality: JPEG quality in [1, 100].
        connect_timeout_s: handshake plus the server's ``hello`` [s].
        request_timeout_s: one request to its chunk [s]; past it ``predict`` raises (the
            controller stops the trace). Keep it under the chunk horizon ``k / fps``.
    """

    url: str
    token: str | None = Field(None, repr=False)
    token_file: Path | None = None
    image_codec: ImageCodec = "raw"
    jpeg_quality: int = Field(90, ge=1, le=100)
    connect_timeout_s: float = Field(10.0, gt=0)
    request_timeout_s: float = Field(5.0, gt=0)

    @field_validator("url")
    @classmethod
    def _websocket_url(cls, url: str) -> str:
        from vitac.runtime.remote.address import parse_remote_model

        if not url.lower().startswith(("ws://", "wss://")):
            raise ValueError(f"expected a policy server address ws://host:port, got {url!r}")
        try:
            parse_remote_model(url)
        except ConfigError as exc:
            raise ValueError(exc.reason) from None
        return url


class RemotePolicy(Policy):
    """A policy served over the network. Build with :meth:`connect`.

    Attributes (besides the OnnxPolicy ones listed in the module docstring):
        url: the server. server: the server's description (model file, providers, version).
        last_round_trip_ms / last_server_infer_ms / last_server_decode_ms: the newest call's
            request-to-reply time, the server's inference time and image-decoding time [ms].
    """

    def __init__(self, config: RemotePolicyConfig, token: str | None):
        """Use :meth:`connect`."""
        self.config, self.url, self._token = config, config.url, token
        self._ws: Any = None
        self._ids = itertools.count(1)
        self.server: dict[str, Any] = {}
        self.last_round_trip_ms = self.last_server_infer_ms = self.last_server_decode_ms = float("nan")

    @classmethod
    def connect(cls, config: RemotePolicyConfig | dict[str, Any]) -> "RemotePolicy":
        """Connect, read the server's metadata and validate it.

        Raises:
            RemoteRefusedError: wrong or missing token. ProtocolMismatchError: another protocol.
            RemotePolicyError: unreachable, timed out, or the server's metadata is invalid.
            ConfigError: an unreadable token file.
        """
        if not isinstance(config, RemotePolicyConfig):
            from vitac.runtime.config import build_config

            config = build_config(RemotePolicyConfig, config)
        policy = cls(config, resolve_token(config.token, config.token_file))
        policy._open()
        return policy

    # ----------------------------------------------------------------- connection
    def _open(self, timeout_s: float | None = None) -> None:
        """Connect and read ``hello`` within ``timeout_s`` [s] (None = ``connect_timeout_s``)."""
        from websockets.exceptions import InvalidHandshake, InvalidStatus
        from websockets.sync.client import connect

        headers = {PROTOCOL_HEADER: str(PROTOCOL_VERSION)}
        if self._token:
            headers[AUTH_HEADER] = f"Bearer {self._token}"
        t = self.config.connect_timeout_s if timeout_s is None else timeout_s
        try:
            ws = connect(self.url, additional_headers=headers, open_timeout=t, compression=None,
                         max_size=MAX_MESSAGE_BYTES, user_agent_header=f"vitac-remote/{PROTOCOL_VERSION}",
                         **_connect_kwargs())
        except InvalidStatus as exc:
            status = exc.response.status_code
            if status == 426:
                raise ProtocolMismatchError(self.url, PROTOCOL_VERSION,
                                            exc.response.headers.get(PROTOCOL_HEADER)) from None
            body = (exc.response.body or b"").decode("utf-8", "replace").strip()
            raise RemoteRefusedError(self.url, status, body or exc.response.reason_phrase) from None
        except (OSError, TimeoutError, InvalidHandshake) as exc:
            raise RemotePolicyError(self.url, f"cannot connect within {t:g} s: {type(exc).__name__}: {exc}") from None
        try:
            hello = self._receive(ws, t, "the server's hello")
        except RemotePolicyError:
            ws.close()
            raise
        problem = check_type(hello, "hello")
        if problem is None and hello.get("protocol") != PROTOCOL_VERSION:
            ws.close()
            raise ProtocolMismatchError(self.url, PROTOCOL_VERSION, hello.get("protocol"))
        if problem is not None or not isinstance(hello.get("metadata"), dict):
            ws.close()
            raise RemotePolicyError(self.url, problem or "hello without a metadata document")
        self._adopt(hello["metadata"])
        self.server = dict(hello.get("server") or {})
        self._ws = ws
        _log.info("policy server %s: model %s, %s space, chunk %d at %g Hz, providers %s, codec %s", self.url,
                  self.server.get("model"), self.state_space, self.chunk_size, self.fps,
                  self.server.get("providers"), self.config.image_codec)

    def _adopt(self, doc: dict[str, Any]) -> None:
        """Take the server's metadata as this policy's (OnnxPolicy's attributes); refuse a change."""
        from pydantic import ValidationError

        from vitac.runtime.preprocessing import ImagePreprocessing

        try:
            meta = ModelMetadata.model_validate(doc)
        except ValidationError as exc:
            raise RemotePolicyError(self.url, f"the server's metadata is invalid: {str(exc)[:300]}") from None
        dumped = meta.model_dump(mode="json")
        if getattr(self, "metadata", None) is not None and dumped != self.metadata:
            raise RemotePolicyError(self.url, "the server now serves another model than at connect "
                                              "(metadata differ); reconnect deliberately (restart the run)")
        self.model_metadata, self.metadata = meta, dumped
        self.state_space, self.chunk_size, self.fps = meta.state_space, meta.chunk_size, meta.fps
        self.stop_rule = meta.stop_rule
        self.state_names: tuple[str, ...] = tuple(meta.state_names)
        self.action_names: tuple[str, ...] = tuple(meta.action_names)
        self.preprocessing: dict[str, ImagePreprocessing] = {
            c: ImagePreprocessing.model_validate(meta.cameras[c].preprocessing) for c in CAMERA_NAMES}
        self.image_shapes: dict[str, tuple[int, int, int]] = {
            c: (meta.cameras[c].height, meta.cameras[c].width, 3) for c in CAMERA_NAMES}

    @property
    def providers(self) -> list[str]:
        """The server's onnxruntime providers, the one running first."""
        return list(self.server.get("providers") or [])

    def _receive(self, ws: Any, timeout_s: float, what: str, limit_s: float | None = None) -> dict[str, Any]:
        """The next message within ``timeout_s`` [s]; ``limit_s`` is the configured limit, for the message."""
        from websockets.exceptions import ConnectionClosed

        try:
            data = ws.recv(timeout=timeout_s)
        except TimeoutError:
            raise RemotePolicyError(self.url, f"no answer within {limit_s or timeout_s:g} s waiting for {what}") from None
        except ConnectionClosed as exc:
            self._drop()
            raise RemotePolicyError(self.url, f"the server went away (connection closed, {_close_reason(exc)}) "
                                              f"waiting for {what}") from None
        except OSError as exc:
            self._drop()
            raise RemotePolicyError(self.url, f"connection lost waiting for {what}: {exc}") from None
        if isinstance(data, str):
            raise RemotePolicyError(self.url, f"text frame waiting for {what}; the protocol is binary msgpack")
        try:
            return unpackb(data)
        except WireFormatError as exc:
            raise RemotePolicyError(self.url, f"malformed message waiting for {what}: {exc}") from None

    def _drop(self) -> None:
        ws, self._ws = self._ws, None
        if ws is not None:
            try:
                ws.close()
            except Exception:  # noqa: BLE001 - already broken
                pass

    def close(self) -> None:
        """Close the connection; idempotent (a later ``predict`` reconnects)."""
        self._drop()

    def __enter__(self) -> "RemotePolicy":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ----------------------------------------------------------------- inference
    def _check_inputs(self, state: np.ndarray, top: np.ndarray, tactile: np.ndarray):
        s = np.asarray(state)
        if s.shape != (STATE_DIM,) or s.dtype.kind not in "fiu":
            raise InputError("state", f"float ({STATE_DIM},) in raw units", describe_array(s))
        s = s.astype(np.float32, copy=False)
        if not np.all(np.isfinite(s)):
            raise InputError("state", "finite values", f"non-finite at {np.flatnonzero(~np.isfinite(s)).tolist()}")
        for name, img in (("top", top), ("tactile", tactile)):
            a = np.asarray(img)
            if a.dtype != np.uint8 or a.shape != self.image_shapes[name]:
                raise InputError(name, f"RGB uint8 {self.image_shapes[name]} (preprocess with policy.preprocessing"
                                       f"[{name!r}].apply)", describe_array(a))
        return s

    def predict(self, state: np.ndarray, top: np.ndarray, tactile: np.ndarray) -> PolicyOutput:
        """One chunk from the server (paper section IV-C, as :meth:`OnnxPolicy.predict`).

        Args:
            state: (16,) raw units of :attr:`state_space`.
            top, tactile: RGB uint8 (H, W, 3), preprocessed with :attr:`preprocessing`.

        Returns:
            ``actions`` float32 (k, 16) raw units, ``completion`` float32 (k,).

        Raises:
            InputError: a wrong dtype, shape or non-finite state (checked before sending).
            RemotePolicyError: the server refused the request, timed out or went away.
        """
        s = self._check_inputs(state, top, tactile)
        gone = None
        if self._ws is not None and _closed(self._ws):  # closed since the last call (restart, crash)
            gone = _closed_reason(self._ws)
            self._drop()
        if self._ws is None:
            try:
                # once, after a failure or close (the next trace meets a restarted server); inside a
                # trace a call must not outlast its request timeout, so neither may the reconnect
                self._open(min(self.config.connect_timeout_s, self.config.request_timeout_s))
            except RemotePolicyError as exc:
                if gone is None or type(exc) is not RemotePolicyError:
                    raise
                raise RemotePolicyError(self.url, f"the server went away (connection closed, {gone}); "
                                                  f"reconnecting failed: {exc.reason}") from None
        cfg = self.config
        request_id = next(self._ids)
        message = {"type": "infer", "id": request_id, "state": s,
                   "top": encode_image(top, cfg.image_codec, cfg.jpeg_quality),
                   "tactile": encode_image(tactile, cfg.image_codec, cfg.jpeg_quality)}
        t0 = time.perf_counter()
        try:
            self._ws.send(packb(message))
        except Exception as exc:  # noqa: BLE001 - ConnectionClosed, OSError: the server is gone
            self._drop()
            raise RemotePolicyError(self.url, f"the server went away (cannot send: {type(exc).__name__}: "
                                              f"{exc})") from None
        deadline = t0 + cfg.request_timeout_s
        while True:  # a reply to an earlier, timed-out request may still be on its way: skip it
            reply = self._receive(self._ws, max(deadline - time.perf_counter(), 1e-3), f"chunk {request_id}",
                                  cfg.request_timeout_s)
            if reply.get("id") == request_id:
                break
            if not isinstance(reply.get("id"), int) or reply["id"] > request_id:
                raise RemotePolicyError(self.url, f"reply for request {reply.get('id')!r}, expected {request_id}")
        self.last_round_trip_ms = (time.perf_counter() - t0) * 1e3
        if reply.get("type") == "error":
            raise RemotePolicyError(self.url, f"refused the request: {reply.get('error')}: {reply.get('message')}")
        problem = check_type(reply, "result")
        actions, completion = reply.get("actions"), reply.get("completion")
        if problem is None and not (isinstance(actions, np.ndarray) and isinstance(completion, np.ndarray)):
            problem = "result without actions/completion arrays"
        if problem is not None:
            raise RemotePolicyError(self.url, problem)
        self.last_server_infer_ms = float(reply.get("infer_ms", float("nan")))
        self.last_server_decode_ms = float(reply.get("decode_ms", float("nan")))
        return PolicyOutput(actions=actions, completion=completion)


def _closed(ws: Any) -> bool:
    """Whether a connection is known to be closing or closed (its close handshake already ran)."""
    from websockets.protocol import State

    return getattr(ws, "state", State.OPEN) in (State.CLOSING, State.CLOSED)


def _closed_reason(ws: Any) -> str:
    """``code 1001 'going away'`` of a closed connection (1006: no close frame, the peer died)."""
    code, reason = getattr(ws, "close_code", None), getattr(ws, "close_reason", "")
    if code in (None, 1006):
        return "no close frame: the server process died or the network dropped"
    return f"code {code}" + (f" {reason!r}" if reason else "")


@functools.cache
def _connect_kwargs() -> dict[str, Any]:
    """Keywords of ``websockets.sync.client.connect`` that only some versions take: no proxy
    (a robot's HTTP proxy must not sit on the control path; >= 15) and ``legacy=True`` (a
    directly returned connection, the >= 17 spelling of the historical behaviour)."""
    import inspect

    try:
        from websockets.sync.client import connect
    except ImportError:
        return {}
    params = inspect.signature(connect).parameters
    return {k: v for k, v in (("proxy", None), ("legacy", True)) if k in params}


def _close_reason(exc: Any) -> str:
    """``code 1001 'going away'`` from a ConnectionClosed (``no close frame`` when the peer died)."""
    rcvd = getattr(exc, "rcvd", None)
    if rcvd is None:
        return "no close frame: the server process died or the network dropped"
    return f"code {rcvd.code}" + (f" {rcvd.reason!r}" if rcvd.reason else "")
