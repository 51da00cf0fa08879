"""``GET /v1/episodes``, ``GET /v1/episodes/{id}``, ``PUT /v1/episodes/{id}/outcome``.

Every run is an episode file in the controller's ``episodes_dir``; its id is the file name
without the extension. Labelling writes the person's verdict into the file atomically
(:mod:`vitac.runtime.evaluation.outcome_label`), so ``vitac report DIR`` can build the paper's table.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam

from vitac.runtime.errors import EpisodeError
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


def summarise(path: Path) -> EpisodeSummary:
    """A one-line summary of an episode file; unreadable files are listed with their error."""
    from vitac.runtime.episode import Episode
    from vitac.runtime.evaluation.outcome_label import read_outcome_label

    try:
        ep = Episode.open(path)
        return EpisodeSummary(id=path.stem, file=str(path), object=ep.meta.object, frames=len(ep),
                              duration_s=len(ep) / ep.meta.fps, outcome=ep.outcome,
                              label=read_outcome_label(path))
    except EpisodeError as exc:
        return EpisodeSummary(id=path.stem, file=str(path), error=exc.reason)


@router.get("/episodes", response_model=list[EpisodeSummary])
def list_all(controller=Depends(get_controller)) -> list[EpisodeSummary]:
    """Every finished episode file, newest last."""
    from vitac.runtime.episode import list_episodes

    return [summarise(p) for p in list_episodes(controller.episodes_dir)]


@router.get("/episodes/{episode_id}", response_model=EpisodeSummary, responses=error_responses(404))
def get_one(episode_id: str = PathParam(..., pattern=ID_PATTERN), controller=Depends(get_controller)) -> EpisodeSummary:
    return summarise(_path_of(controller, episode_id))


@router.put("/episodes/{episode_id}/outcome", response_model=EpisodeSummary,
            dependencies=[Depends(require_token)], responses=error_responses(400, 401, 403, 404))
def label_outcome(body: OutcomeRequest, episode_id: str = PathParam(..., pattern=ID_PATTERN),
                  controller=Depends(get_controller)) -> EpisodeSummary:
    """Record a person's outcome label for a trial (the paper's classes)."""
    from vitac.runtime.evaluation.outcome_label import write_outcome_label

    path = _path_of(controller, episode_id)
    write_outcome_label(path, body.model_dump())
    return summarise(path)
