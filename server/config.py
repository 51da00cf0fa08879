"""The daemon's configuration (``robot.yaml``): API binding, auth, episodes, the controller.

Loaded with :func:`vitac.runtime.config.load_config`, so every error names the field and
the file (``vitac serve --check-config robot.yaml``). ``vitac serve --sim`` builds the
embedded default (simulated YuMi, object and sensors) without a file.
"""
from __future__ import annotations

import ipaddress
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
    """

    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    token: str | None = Field(None, min_length=16)
    token_file: Path | None = None
    cors_origins: list[str] = []
    stream_fps: float = Field(10.0, gt=0, le=60)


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

    @model_validator(mode="after")
    def _expert_only_in_sim(self) -> "DaemonConfig":
        if self.policy == "expert" and self.backend != "sim":
            raise ValueError("policy 'expert' needs ground truth and runs only with backend 'sim'")
        return self


def is_loopback(host: str) -> bool:
    """Whether ``host`` binds only the loopback interface (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
