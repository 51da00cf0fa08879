"""The metadata an exported ONNX policy carries: schema version, JSON document, validation.

Export (``vitac.export``) writes two ``metadata_props`` entries into the ONNX file and the
runtime reads only them (DESIGN.md "The ONNX contract"):

- ``vitac_schema``: the schema version string, :data:`SCHEMA_VERSION` (``vitac-policy/1``).
- ``vitac_metadata``: one JSON document, :class:`ModelMetadata`.

Versioning rule: within one schema version keys are only ever *added* (an older runtime
ignores keys it does not know); any change of meaning or removal bumps the version, and
the runtime refuses a version it does not know with a message naming the versions it does.

The document holds everything the runtime needs and nothing it must guess: the control
rate [Hz], the chunk size ``k`` (paper section IV-C), the state space and the name of every
state and action element, each camera's preprocessing (crop/resize, which the runtime
applies before the graph), the normalisation statistics baked into the graph, the policy
and training configs, the dataset fingerprint, the code version and the export options.
This module is torch-free.
"""
from __future__ import annotations

import dataclasses
import json
import math
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from vitac.runtime.errors import ModelError
from vitac.runtime.spaces import STATE_DIM, element_names

__all__ = [
    "SCHEMA_VERSION", "KNOWN_SCHEMAS", "SCHEMA_KEY", "METADATA_KEY", "CAMERA_NAMES",
    "MetadataError", "UnknownSchemaError", "CameraMetadata", "NormalisationStats", "CodeVersion",
    "QuantizationInfo", "ExportInfo", "StopRule", "ModelMetadata", "parse_metadata_props", "metadata_props", "OnnxHeader",
    "read_onnx_header",
]

#: The schema this runtime writes and reads.
SCHEMA_VERSION = "vitac-policy/1"
#: Every schema version this runtime can read.
KNOWN_SCHEMAS: tuple[str, ...] = (SCHEMA_VERSION,)
#: ``metadata_props`` key holding the schema version.
SCHEMA_KEY = "vitac_schema"
#: ``metadata_props`` key holding the JSON document.
METADATA_KEY = "vitac_metadata"
#: The image inputs of the graph, in input order after ``state``.
CAMERA_NAMES: tuple[str, str] = ("top", "tactile")
#: Highest control rate a model may declare [Hz] (the servo loop runs at 250 Hz).
MAX_FPS = 1000.0
#: Largest image side a model may declare [px].
MAX_IMAGE_PX = 8192

#: A JSON number that must be finite (NaN / Infinity, which ``json.loads`` accepts, are refused).
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class MetadataError(ModelError):
    """The model's metadata is missing, not JSON, or lacks/mistypes a key.

    Attributes:
        source: the model file (or ``"<bytes>"``).
        key: dotted name of the offending key (``cameras.top.height``), None for the whole document.
        reason: what is wrong.
    """

    def __init__(self, source: str, key: str | None, reason: str):
        self.source, self.key, self.reason = source, key, reason
        where = f" key {key!r}" if key else ""
        super().__init__(f"model {source!r}: metadata{where}: {reason}")


class UnknownSchemaError(ModelError):
    """The model declares a schema version this runtime does not know.

    Attributes:
        source: the model file.
        schema: the version found (None when the model has no ``vitac_schema`` at all).
        known: the versions this runtime reads.
    """

    def __init__(self, source: str, schema: str | None, known: tuple[str, ...] = KNOWN_SCHEMAS):
        self.source, self.schema, self.known = source, schema, known
        if schema is None:
            why = (f"no {SCHEMA_KEY!r} metadata entry: not a vitac-tracing export "
                   f"(export it with `vitac export`)")
        else:
            why = (f"schema {schema!r} is not one this runtime reads ({', '.join(known)}); "
                   f"re-export the model with this version or upgrade vitac-tracing")
        super().__init__(f"model {source!r}: {why}")


class _Doc(BaseModel):
    """Base of the metadata models: additive keys allowed (see the versioning rule)."""

    model_config = ConfigDict(extra="allow", frozen=True)


class CameraMetadata(_Doc):
    """One image input: its preprocessing and the size the graph takes.

    Attributes:
        preprocessing: ``ImagePreprocessing.model_dump()`` (crop ``(x, y, width, height)``
            [px] in the source frame, output ``size (width, height)`` [px], interpolation,
            ``start_frame``: the graph takes the run's first frame beside the current one).
        height: image rows the graph takes [px].
        width: image columns the graph takes [px].
    """

    preprocessing: dict[str, Any]
    height: int = Field(gt=0, le=MAX_IMAGE_PX)
    width: int = Field(gt=0, le=MAX_IMAGE_PX)

    @model_validator(mode="after")
    def _size_matches_preprocessing(self) -> "CameraMetadata":
        size = self.preprocessing.get("size")
        if size is not None:
            # with the start frame the graph takes two frames side by side (ImagePreprocessing.input_size)
            wide = 2 if self.preprocessing.get("start_frame") else 1
            if (wide * int(size[0]), int(size[1])) != (self.width, self.height):
                beside = " twice as wide, start frame beside" if wide == 2 else ""
                raise ValueError(f"preprocessing size (width, height) {tuple(size)}{beside} does not match "
                                 f"the graph input (width {self.width}, height {self.height})")
        if self.height <= 0 or self.width <= 0:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        return self


class NormalisationStats(_Doc):
    """The statistics baked into the graph: ``x_norm = (x - mean) / std`` per element (raw units)."""

    state_mean: list[FiniteFloat]
    state_std: list[FiniteFloat]
    action_mean: list[FiniteFloat]
    action_std: list[FiniteFloat]

    @field_validator("state_mean", "state_std", "action_mean", "action_std")
    @classmethod
    def _sixteen(cls, v: list[float]) -> list[float]:
        if len(v) != STATE_DIM:
            raise ValueError(f"expected {STATE_DIM} values, got {len(v)}")
        return v

    @field_validator("state_std", "action_std")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        bad = [i for i, x in enumerate(v) if not x > 0]
        if bad:
            raise ValueError(f"standard deviations must be > 0 (the graph divides by them); element(s) {bad} "
                             f"are {[v[i] for i in bad]}")
        return v


class CodeVersion(_Doc):
    """What produced the model: package version and git commit (None outside a checkout)."""

    vitac: str
    git_commit: str | None = None
    git_dirty: bool | None = None


class QuantizationInfo(_Doc):
    """How an int8 file was quantized, and the CPUs whose fast kernels compute it exactly.

    Added within ``vitac-policy/1``: an int8 file written before it has ``export.quantization``
    None (its weights were 8-bit unless exported with ``--reduce-range``).

    Attributes:
        kind: ``int8-qdq`` (static QuantizeLinear/DequantizeLinear pairs around the quantized ops).
        activations: ``uint8`` (asymmetric, per tensor).
        weights: ``int8 per-channel`` (symmetric, per output channel).
        weight_bits: 7 (values in ``[-64, 64]``: exact on every CPU) or 8 (``[-127, 127]``:
            exact with x86 VNNI and on Arm; :mod:`vitac.runtime.int8_cpu`).
        targets: the CPUs it is made for, in words.
        ops: which weight ops were quantized (``conv``, ``mixed``, ``all``).
        calibration_frames: episode frames the activation ranges came from.
    """

    kind: str = "int8-qdq"
    activations: str = "uint8"
    weights: str = "int8 per-channel"
    weight_bits: int = Field(ge=2, le=8)
    targets: str
    ops: str | None = None
    calibration_frames: int | None = None


class ExportInfo(_Doc):
    """How the file was exported.

    Attributes:
        precision: ``fp32`` | ``fp16`` (float16 weights/compute, float32/uint8 I/O) |
            ``int8`` (static QDQ quantization).
        opset: ONNX default-domain opset.
        ir_version: ONNX IR version of the file.
        batch: ``"dynamic"`` or the static batch size.
        created: ISO-8601 UTC time of the export.
        source: checkpoint path it came from.
        verification: error report of the export check (or None with ``--no-verify``).
        quantization: int8 only: :class:`QuantizationInfo` (None otherwise, and in older int8 files).
    """

    precision: Literal["fp32", "fp16", "int8"]
    opset: int
    ir_version: int
    batch: str | int = "dynamic"
    created: str
    source: str | None = None
    exporter: str | None = None
    torch: str | None = None
    verification: dict[str, Any] | None = None
    quantization: QuantizationInfo | None = None


class StopRule(_Doc):
    """The stop-rule settings a model was calibrated with (docs/controller.md, "The model's stop rule").

    The completion threshold and the tactile end's gate belong to a policy, not to a robot: the
    gate must sit above what the head reads on a hem lifting off the gel and below what it
    reads at an unseen object's end (docs/simulator-mujoco.md, session 13), and each training
    puts those elsewhere. A model that carries them is deployed with them: the controller
    takes each one unless the run's own configuration sets that field (then the configuration
    wins: ``--set tactile_end_gate=null`` turns the model's gate off). Written by
    ``vitac model stop-rule MODEL --set ...``, which edits only this entry.

    Attributes:
        completion_threshold: predicted completion ``Î`` that counts as done, in (0, 1]
            (None: the controller's default, 0.985).
        tactile_end_gate: ``Î`` from which a free end seen in the pad ends the trace, in [0, 1]
            (None: the paper's rule, completion only).
        tactile_end_margin: how far ahead of the pad centre that end may be, a fraction of the
            tactile image width in [-0.5, 0.5] (None: the controller's 0.33).
        calibrated_on: how the values were chosen, free text (e.g. the evaluation that set them).
    """

    completion_threshold: float | None = Field(None, gt=0.0, le=1.0, allow_inf_nan=False)
    tactile_end_gate: float | None = Field(None, ge=0.0, le=1.0, allow_inf_nan=False)
    tactile_end_margin: float | None = Field(None, ge=-0.5, le=0.5, allow_inf_nan=False)
    calibrated_on: str | None = None

    #: the fields that are controller settings (:class:`~vitac.runtime.control.config.ControllerConfig`).
    SETTINGS: ClassVar[tuple[str, ...]] = ("completion_threshold", "tactile_end_gate", "tactile_end_margin")

    def settings(self) -> dict[str, float]:
        """The controller settings this rule gives (the fields that are not None)."""
        return {k: getattr(self, k) for k in self.SETTINGS if getattr(self, k) is not None}


class ModelMetadata(_Doc):
    """The ``vitac_metadata`` JSON document (schema ``vitac-policy/1``).

    Attributes:
        fps: control rate the policy was trained at [Hz] (paper: 30).
        chunk_size: actions per prediction ``k`` (paper: 60).
        state_space: ``cartesian`` (2 TCP poses ``x y z qw qx qy qz`` [m] + 2 grippers [m])
            or ``joint`` (14 joints [rad] + 2 grippers [m]).
        state_names: the 16 state element names, in input order.
        action_names: the 16 action element names, in output order.
        cameras: ``top`` and ``tactile`` -> :class:`CameraMetadata`.
        normalisation: the statistics inside the graph.
        policy_config: the model configuration (architecture, chunk size...).
        train_config: the training configuration (losses, lambdas, augmentation...).
        dataset_fingerprint: hash of the training episode set (None if unknown).
        code_version: what produced the model.
        export: how it was exported.
        stop_rule: the stop-rule settings the model was calibrated with (:class:`StopRule`;
            None: the controller's own; added within ``vitac-policy/1``, older runtimes ignore it).
    """

    fps: float = Field(gt=0, le=MAX_FPS, allow_inf_nan=False)
    chunk_size: int = Field(ge=1, le=100_000)
    state_space: Literal["cartesian", "joint"]
    state_names: list[str]
    action_names: list[str]
    cameras: dict[str, CameraMetadata]
    normalisation: NormalisationStats
    policy_config: dict[str, Any]
    train_config: dict[str, Any]
    dataset_fingerprint: str | None
    code_version: CodeVersion
    export: ExportInfo
    stop_rule: StopRule | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "ModelMetadata":
        if not (math.isfinite(self.fps) and self.fps > 0):  # also held by the field's constraints
            raise ValueError(f"fps must be a finite number > 0, got {self.fps}")
        if self.chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, got {self.chunk_size}")
        expected = list(element_names(self.state_space))
        for key in ("state_names", "action_names"):
            if getattr(self, key) != expected:
                raise ValueError(f"{key} {getattr(self, key)} are not the {self.state_space} names {expected}")
        missing = [c for c in CAMERA_NAMES if c not in self.cameras]
        if missing:
            raise ValueError(f"cameras lacks {missing}; expected {list(CAMERA_NAMES)}")
        return self

    def to_json(self) -> str:
        """The document as compact JSON (what goes into ``vitac_metadata``)."""
        return json.dumps(self.model_dump(mode="json"), separators=(",", ":"), sort_keys=True)


def _first_problem(exc: ValidationError) -> tuple[str | None, str]:
    err = exc.errors()[0]
    key = ".".join(str(p) for p in err.get("loc", ())) or None
    if err.get("type") == "missing":
        return key, "missing (the exporter that wrote this file is incomplete or the file was edited)"
    return key, f"{err.get('msg', 'invalid')} (got {err.get('input')!r:.200})"


def parse_metadata_props(props: dict[str, str], source: str = "<bytes>") -> ModelMetadata:
    """Validate a model's ``metadata_props`` into :class:`ModelMetadata`.

    Args:
        props: the ONNX ``metadata_props`` as a mapping (onnxruntime's
            ``get_modelmeta().custom_metadata_map`` or ``{p.key: p.value}``).
        source: the file name for error messages.

    Raises:
        UnknownSchemaError: no ``vitac_schema`` entry, or a version not in :data:`KNOWN_SCHEMAS`.
        MetadataError: ``vitac_metadata`` missing, not JSON, or a key missing/invalid (named).
    """
    schema = props.get(SCHEMA_KEY)
    if schema not in KNOWN_SCHEMAS:
        raise UnknownSchemaError(source, schema)
    raw = props.get(METADATA_KEY)
    if raw is None:
        raise MetadataError(source, None, f"no {METADATA_KEY!r} entry in metadata_props")
    try:
        doc = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise MetadataError(source, None, f"{METADATA_KEY!r} is not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise MetadataError(source, None, f"{METADATA_KEY!r} is a {type(doc).__name__}, expected a JSON object")
    try:
        return ModelMetadata.model_validate(doc)
    except ValidationError as exc:
        key, reason = _first_problem(exc)
        raise MetadataError(source, key, reason) from None


def metadata_props(metadata: ModelMetadata) -> dict[str, str]:
    """The two ``metadata_props`` entries that carry ``metadata`` (inverse of :func:`parse_metadata_props`)."""
    return {SCHEMA_KEY: SCHEMA_VERSION, METADATA_KEY: metadata.to_json()}


@dataclasses.dataclass(frozen=True)
class OnnxHeader:
    """The top-level facts of an ONNX file, read without onnx or a session.

    Attributes:
        ir_version: the file's IR version.
        opsets: domain (``""`` = default) -> opset version.
        producer: ``producer_name producer_version``.
        metadata_props: the ``metadata_props`` entries.
        graph_bytes: size of the serialised graph [bytes].
    """

    ir_version: int
    opsets: dict[str, int]
    producer: str
    metadata_props: dict[str, str]
    graph_bytes: int


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(data) or shift > 63:
            raise ValueError("truncated or overlong varint")
        b = data[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def _fields(data: bytes):
    """(field number, wire type, value) of one protobuf message; value is int or bytes."""
    pos = 0
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if number == 0:
            raise ValueError("field number 0")
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 1:
            value, pos = data[pos:pos + 8], pos + 8
        elif wire == 2:
            n, pos = _varint(data, pos)
            if pos + n > len(data):
                raise ValueError("length-delimited field runs past the end")
            value, pos = data[pos:pos + n], pos + n
        elif wire == 5:
            value, pos = data[pos:pos + 4], pos + 4
        else:
            raise ValueError(f"wire type {wire}")
        yield number, wire, value


def read_onnx_header(data: bytes) -> OnnxHeader:
    """Parse an ONNX ``ModelProto``'s top level (IR version, opsets, producer, metadata_props).

    A minimal protobuf wire-format reader, so the runtime needs neither the ``onnx`` package
    nor an inference session to read a model's metadata (``vitac model info`` on a robot).

    Raises:
        ValueError: the bytes are not a protobuf ``ModelProto`` with an IR version and a graph.
    """
    ir_version, producer, graph_bytes = None, [], None
    opsets: dict[str, int] = {}
    props: dict[str, str] = {}
    for number, wire, value in _fields(data):
        if number == 1 and wire == 0:
            ir_version = value
        elif number in (2, 3) and wire == 2:
            producer.append(value.decode("utf-8", "replace"))
        elif number == 7 and wire == 2:
            graph_bytes = len(value)
        elif number == 8 and wire == 2:
            sub = {n: v for n, _, v in _fields(value)}
            domain = sub.get(1, b"")
            opsets[domain.decode() if isinstance(domain, bytes) else ""] = int(sub.get(2, 0))
        elif number == 14 and wire == 2:
            sub = {n: v for n, _, v in _fields(value)}
            props[bytes(sub.get(1, b"")).decode("utf-8")] = bytes(sub.get(2, b"")).decode("utf-8")
    if ir_version is None or graph_bytes is None:
        raise ValueError("no ir_version or no graph: not an ONNX ModelProto")
    return OnnxHeader(ir_version=int(ir_version), opsets=opsets, producer=" ".join(producer),
                      metadata_props=props, graph_bytes=graph_bytes)
