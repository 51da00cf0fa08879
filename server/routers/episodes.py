"""``GET /v1/episodes``, ``GET /v1/episodes/{id}``, ``PUT /v1/episodes/{id}/outcome``.

Every run is an episode file in the controller's ``episodes_dir``; its id is the file name
without the extension. Labelling writes the person's verdict into the file atomically
(:mod:`vitac.runtime.evaluation.outcome_label`), so ``vitac report DIR`` can build the paper's table.

The list comes from the directory's index (:mod:`vitac.runtime.episode.index`): one ``stat``
per file, a file opened only when it changed since it was indexed, so polling it costs the
servo loop nothing measurable. A file that fails its checksums (or cannot be read at all) is
listed with its one-line ``error`` and the list still answers 200.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam

from vitac.server.deps import get_controller, require_token
from vitac.server.schemas import EpisodeSummary, OutcomeRequest, error_responses

router = APIRouter(tags=["episodes"])
ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$"


def _path_of(controller: Any, episode_id: str) -> Path:
    from vitac.runtime.episode import list_episodes

    for path in list_episodes(controller.episodes_dir):
        if path.stem == episode_id:
            return path
    raise HTTPException(404, f"no episode {episode_id!r} in {controller.episodes_dir}")


def _finite(value: Any) -> Any:
    """``value`` with NaN/Infinity replaced by None: a recorded outcome may hold them, JSON cannot."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def _summary(entry: Any) -> EpisodeSummary:
    """The API's summary of an index entry (:class:`vitac.runtime.episode.index.IndexEntry`)."""
    if entry.error is not None:
        return EpisodeSummary(id=entry.id, file=str(entry.path), error=entry.error)
    return EpisodeSummary(id=entry.id, file=str(entry.path), object=entry.object, frames=entry.frames,
                          duration_s=_finite(entry.duration_s), outcome=_finite(entry.outcome),
                          label=_finite(entry.label))


def summarise(path: Path) -> EpisodeSummary:
    """The summary of one episode file from its directory's index; an unreadable file carries its error."""
    from vitac.runtime.episode.index import list_index, summarise_file

    entry = next((e for e in list_index(path.parent) if e.path.name == path.name), None)
    return _summary(entry if entry is not None else summarise_file(path))


@router.get("/episodes", response_model=list[EpisodeSummary])
def list_all(controller=Depends(get_controller)) -> list[EpisodeSummary]:
    """Every finished episode file, newest last; unreadable ones flagged with ``error``."""
    from vitac.runtime.episode.index import list_index

    return [_summary(e) for e in list_index(controller.episodes_dir)]


@router.get("/episodes/{episode_id}", response_model=EpisodeSummary, responses=error_responses(404))
def get_one(episode_id: str = PathParam(..., pattern=ID_PATTERN), controller=Depends(get_controller)) -> EpisodeSummary:
    from vitac.runtime.episode.index import list_index

    for entry in list_index(controller.episodes_dir):
        if entry.id == episode_id:
            return _summary(entry)
    raise HTTPException(404, f"no episode {episode_id!r} in {controller.episodes_dir}")


@router.put("/episodes/{episode_id}/outcome", response_model=EpisodeSummary,
            dependencies=[Depends(require_token)], responses=error_responses(400, 401, 403, 404))
def label_outcome(body: OutcomeRequest, episode_id: str = PathParam(..., pattern=ID_PATTERN),
                  controller=Depends(get_controller)) -> EpisodeSummary:
    """Record a person's outcome label for a trial (the paper's classes)."""
    from vitac.runtime.evaluation.outcome_label import write_outcome_label

    path = _path_of(controller, episode_id)
    write_outcome_label(path, body.model_dump())  # refreshes the file's index entry
    return summarise(path)
