"""EvalConfig: what a closed-loop evaluation runs, and which model file it loads."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import ModelError

__all__ = ["EvalConfig", "BundledModelMissing", "default_model_path", "resolve_model"]


class BundledModelMissing(ModelError):
    """``--model`` was not given and the bundled policy is not installed.

    Attributes:
        path: where the bundled model was looked for.
    """

    def __init__(self, path: Path):
        self.path = path
        super().__init__(f"no --model given and the bundled policy {str(path)!r} does not exist; "
                         f"pass --model MODEL.onnx, evaluate the scripted expert with --policy expert, "
                         f"or build the bundled sim policy with `make sim-model`")


def default_model_path() -> Path:
    """The bundled simulator policy: ``vitac.runtime.assets.ASSETS_DIR / "sim_policy.onnx"``."""
    from vitac.runtime import assets

    base = getattr(assets, "ASSETS_DIR", None)
    return (Path(base) if base is not None else Path(assets.__file__).parent) / "sim_policy.onnx"


def resolve_model(model: str | Path | None, policy: str = "onnx") -> Path | None:
    """The model file an evaluation runs: ``model``, else the bundled one; None for the expert.

    Raises:
        BundledModelMissing: no ``model`` and no bundled policy.
        ModelError: ``model`` names a file that does not exist.
    """
    if policy == "expert":
        return None
    if model is None:
        path = default_model_path()
        if not path.is_file():
            raise BundledModelMissing(path)
        return path
    path = Path(model)
    from vitac.runtime.remote.address import is_remote_model

    if is_remote_model(model):  # a policy server (ws://host:port): load_policy connects to it
        return path
    if not path.is_file():
        raise ModelError(f"model file {str(path)!r} does not exist (expected an exported .onnx from `vitac export`)")
    return path


class EvalConfig(ConfigModel):
    """What an evaluation runs.

    Attributes:
        objects: simulator object presets (paper: the seen ``shoelace, cable, towel, cloth``).
        trials: trials per object (paper: 10; ``make ablation``: >= 25 per object).
        seed: base seed; scene seeds derive from it (:func:`~vitac.runtime.evaluation.seeds.trial_seed`).
        policy: ``onnx`` (an exported model) or ``expert`` (the scripted tactile-servo expert).
        model: the ``.onnx`` file (``policy="onnx"``); None = the bundled sim policy.
        image_size: side of both rendered camera images [px]; None = the model's input size
            when its preprocessing has no crop, else the simulator's default (480).
        workers: parallel processes (1 = in this process).
        threads: onnxruntime intra-op threads per process (0 = all cores when ``workers == 1``,
            one per process otherwise).
        inference_latency_s: modelled inference latency of an ONNX policy in simulated time
            [s] (fixed, for reproducibility); None = the measured wall time of each call.
        max_duration_s: longest trial before a controlled stop, in simulated time [s]
            (None = the controller's default, 60 s).
        trial_timeout_s: wall-clock limit of one trial [s]; past it the evaluation fails.
        episodes_dir: record every trial as an episode file there (None = no files).
        controller: further :class:`~vitac.runtime.control.config.ControllerConfig` overrides.
        sim: :class:`~vitac.runtime.sim.sim_config.SimConfig` overrides (e.g. camera delays).
    """

    objects: tuple[str, ...] = ("shoelace", "cable", "towel", "cloth")
    trials: int = Field(20, ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    policy: Literal["onnx", "expert"] = "onnx"
    model: Path | None = None
    image_size: int | None = Field(None, ge=16, le=4096)
    workers: int = Field(1, ge=1, le=256)
    threads: int = Field(0, ge=0, le=256)
    inference_latency_s: float | None = Field(0.03, ge=0.0, le=10.0)
    max_duration_s: float | None = Field(None, gt=0.0, le=3600.0)
    trial_timeout_s: float = Field(900.0, gt=0.0)
    episodes_dir: Path | None = None
    controller: dict[str, Any] = Field(default_factory=dict)
    sim: dict[str, Any] = Field(default_factory=dict)

    @field_validator("objects", mode="before")
    @classmethod
    def _split(cls, v: Any) -> Any:
        if isinstance(v, str):
            v = [s.strip() for s in v.split(",") if s.strip()]
        return v

    @field_validator("objects")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        from vitac.runtime.sim.objects import PRESETS

        if not v:
            raise ValueError("at least one object preset is needed")
        unknown = [o for o in v if o not in PRESETS]
        if unknown:
            raise ValueError(f"unknown object preset(s) {unknown}; known: {sorted(PRESETS)}")
        if len(set(v)) != len(v):
            raise ValueError(f"objects repeated: {list(v)}")
        return v
