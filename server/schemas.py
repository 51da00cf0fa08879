"""Request and response bodies of the REST API (validated; 422 names the field)."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class StartRequest(BaseModel):
    """``POST /v1/tracing/start`` — every field optional; the controller's defaults apply."""

    model_config = ConfigDict(extra="forbid")
    object_label: str | None = Field(None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_. -]+$",
                                     description="what is being traced (recorded; selects the sim preset)")
    completion_threshold: float | None = Field(None, gt=0.0, le=1.0,
                                               description="predicted completion that stops the trace")
    max_duration_s: float | None = Field(None, gt=0.0, le=600.0, description="hard time limit [s]")


class StartResponse(BaseModel):
    episode_id: str
    state: str


class StateResponse(BaseModel):
    state: str


OutcomeLabel = Literal["success", "robot_collision", "early_stopping", "over_tracing", "object_dropping"]


class OutcomeRequest(BaseModel):
    """``PUT /v1/episodes/{id}/outcome`` — a person's verdict on a real trial (paper IV-D)."""

    model_config = ConfigDict(extra="forbid")
    outcome: OutcomeLabel
    completion_ratio: float | None = Field(None, ge=0.0, le=1.5, description="||p_T - p_0|| / L if measured")
    notes: str = Field("", max_length=2000)
    labelled_by: str = Field("", max_length=128)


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
             404: "not found", 409: "conflicts with the controller's state (running, fault latched, "
             "or start refused: the reason says why)", 503: "model unavailable"}
    return {c: {"model": ErrorBody, "description": words[c]} for c in codes}
