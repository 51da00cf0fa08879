"""The daemon's configuration (``robot.yaml``): API binding, auth, episodes, the controller.

Loaded with :func:`vitac.runtime.config.load_config`, so every error names the field and
the file (``vitac serve --check-config robot.yaml``). ``vitac serve --sim`` builds the
embedded default (simulated YuMi, object and sensors) without a file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel


class ApiConfig(ConfigModel):
    """HTTP binding and security.

    Attributes:
        host: bind address; loopback by default. A non-loopback bind requires a token.
        port: TCP port.
        token: bearer token (prefer ``token_file`` or ``VITAC_API_TOKEN`` over inline secrets).
        token_file: file whose first line is the bearer token.
        cors_origins: allowed CORS origins; empty (the default) means no CORS headers at all.
        stream_fps: frame rate of the MJPEG views [Hz].
        max_connections: open TCP connections at most; past it the connection idle longest
            (no request in progress) is closed, else the new one (see :mod:`vitac.server.connections`).
        header_timeout_s: a connection must deliver a complete request head within this
            time of opening (or of its previous response) [s], else it is closed.
        keep_alive_s: idle time after a response before a keep-alive connection is closed [s].
        max_header_bytes: size of a request head at most [bytes] (larger: 400).
        max_body_bytes: size of a request body at most [bytes] (larger: 413, refused unread).
        body_timeout_s: time to receive a whole request body at most [s] (slower: 408).
        sse_clients_max: open ``/v1/events`` streams at most (over: 503).
        sse_clients_per_peer: open event streams per client address at most (over: 429).
        sse_clients_reserved: of ``sse_clients_max``, slots only a client with the token may take.
        stream_clients_max: open MJPEG views at most, both views together (over: 503).
        stream_clients_per_peer: open MJPEG views per client address at most (over: 429).
    """

    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    token: str | None = Field(None, min_length=16)
    token_file: Path | None = None
    cors_origins: list[str] = []
    stream_fps: float = Field(10.0, gt=0, le=60, allow_inf_nan=False)
    max_connections: int = Field(1000, ge=8, le=60000)
    header_timeout_s: float = Field(10.0, gt=0, le=300, allow_inf_nan=False)
    keep_alive_s: int = Field(5, ge=1, le=300)
    max_header_bytes: int = Field(16384, ge=1024, le=1 << 20)
    max_body_bytes: int = Field(65536, ge=1024, le=1 << 26)
    body_timeout_s: float = Field(10.0, gt=0, le=300, allow_inf_nan=False)
    sse_clients_max: int = Field(64, ge=1, le=10000)
    sse_clients_per_peer: int = Field(8, ge=1, le=10000)
    sse_clients_reserved: int = Field(8, ge=0, le=10000)
    stream_clients_max: int = Field(32, ge=1, le=10000)
    stream_clients_per_peer: int = Field(8, ge=1, le=10000)

    @model_validator(mode="after")
    def _reserve_below_total(self) -> "ApiConfig":
        if self.sse_clients_reserved >= self.sse_clients_max:
            raise ValueError(f"sse_clients_reserved ({self.sse_clients_reserved}) must be below "
                             f"sse_clients_max ({self.sse_clients_max})")
        return self


class SimBackendConfig(ConfigModel):
    """The embedded simulator backend.

    Attributes:
        object: simulator object preset traced by default.
        seed: layout seed of the first trace (incremented per trace).
        image_size: top-camera and tactile render size [px] (96: the bundled policy's input).
        realtime: pace the simulator at wall-clock time (the daemon does; eval does not).
    """

    object: str = "cable"
    seed: int = 0
    image_size: int = Field(96, ge=32, le=1024)
    realtime: bool = True


class LoggingConfig(ConfigModel):
    """Structured logs: one line per event; ``json`` for machines."""

    json_lines: bool = False
    level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"


class DaemonConfig(ConfigModel):
    """Everything ``vitac serve`` needs.

    Attributes:
        backend: ``sim`` (embedded default) or ``egm`` (ABB YuMi over EGM; see ``robot``).
        model: path of the exported ONNX policy; None = the bundled simulator policy,
            or the scripted expert when ``policy: expert``.
        policy: ``onnx`` (a model file) or ``expert`` (the simulator's scripted expert; sim only).
        episodes_dir: where every run is recorded as an episode file.
        teleop: teleoperation (leader, haptics, settings, recording defaults;
            :mod:`vitac.runtime.teleop.factory`); empty = the simulated operator on the simulator.
    """

    backend: Literal["sim", "egm"] = "sim"
    model: Path | None = None
    policy: Literal["onnx", "expert"] = "onnx"
    episodes_dir: Path = Path("episodes")
    api: ApiConfig = ApiConfig()
    sim: SimBackendConfig = SimBackendConfig()
    logging: LoggingConfig = LoggingConfig()
    robot: dict = {}
    controller: dict = {}
    teleop: dict = {}

    @model_validator(mode="after")
    def _expert_only_in_sim(self) -> "DaemonConfig":
        if self.policy == "expert" and self.backend != "sim":
            raise ValueError("policy 'expert' needs ground truth and runs only with backend 'sim'")
        return self


