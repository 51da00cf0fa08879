"""Request and response bodies of the REST API (validated; 422 names the field)."""
from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field


def _no_lone_surrogates(text: str) -> str:
    """Refuse text that cannot be written as UTF-8 (a lone surrogate such as ``"\\ud800"``)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise ValueError(f"text holds a lone surrogate (U+{ord(text[exc.start]):04X}) at position "
                         f"{exc.start}; expected valid Unicode") from None
    return text


#: a string that can be stored and echoed as UTF-8.
Text = Annotated[str, AfterValidator(_no_lone_surrogates)]


class RequestModel(BaseModel):
    """Base of every request body: unknown keys refused, strict types (``true`` or ``"0.5"``
    is no number, ``1`` no string), finite numbers only (NaN and Infinity refused)."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class StartRequest(RequestModel):
    """``POST /v1/tracing/start`` — every field optional; the controller's defaults apply."""

    object_label: Text | None = Field(None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_. -]+$",
                                     description="what is being traced (recorded; selects the sim preset)")
    completion_threshold: float | None = Field(None, gt=0.0, le=1.0,
                                               description="predicted completion that stops the trace")
    max_duration_s: float | None = Field(None, gt=0.0, le=600.0, description="hard time limit [s]")
    pretrace: bool = Field(False, description="run the pre-trace first (open, move to the start posture, tactile "
                                             "reference, close, confirm contact); the trace starts if it succeeds")


class RecordingStartRequest(RequestModel):
    """``POST /v1/recording/start`` — every field optional; the config's ``teleop.recording`` defaults apply."""

    object: Text | None = Field(None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_. -]+$")
    operator: Text | None = Field(None, min_length=1, max_length=64)
    episodes: int | None = Field(None, ge=1, le=10_000)


class RecordingSaveRequest(RequestModel):
    """``POST /v1/recording/save`` — ``force`` keeps an episode that failed the health gate."""

    force: bool = False


class StartResponse(BaseModel):
    episode_id: str
    state: str


class StateResponse(BaseModel):
    state: str


OutcomeLabel = Literal["success", "robot_collision", "early_stopping", "over_tracing", "object_dropping"]


class OutcomeRequest(RequestModel):
    """``PUT /v1/episodes/{id}/outcome`` — a person's verdict on a real trial (paper IV-D)."""

    outcome: OutcomeLabel
    completion_ratio: float | None = Field(None, ge=0.0, le=1.5, description="||p_T - p_0|| / L if measured")
    notes: Text = Field("", max_length=2000)
    labelled_by: Text = Field("", max_length=128)


class HealthResponse(BaseModel):
    status: Literal["ok"]
    version: str
    state: str
    auth: bool


class EpisodeSummary(BaseModel):
    id: str
    file: str
    object: str | None = None
    frames: int | None = None
    duration_s: float | None = None
    outcome: dict[str, Any] | None = None
    label: dict[str, Any] | None = None
    error: str | None = None


class ErrorBody(BaseModel):
    """Every non-validation error: what went wrong, in words; never a traceback."""

    detail: str
    error: str | None = None
    reason: str | None = None
    state: str | None = None
    field: str | None = None


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for the error codes a route can return."""
    words = {400: "malformed request body", 401: "missing bearer token", 403: "invalid token",
             404: "not found", 408: "request body too slow", 409: "conflicts with the controller's state "
             "(running, fault latched, or start refused: the reason says why)",
             413: "request body over the size limit (refused unread)",
             429: "too many open streams from this client", 503: "model unavailable, or too many open streams",
             507: "the episode file cannot be written: the episodes directory is read-only, missing or full"}
    return {c: {"model": ErrorBody, "description": words[c]} for c in codes}
