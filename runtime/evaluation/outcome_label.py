"""A person's outcome verdict on a recorded trial, stored in its episode file.

On a real robot nobody knows the outcome but the person watching; the daemon's
``PUT /v1/episodes/{id}/outcome`` records it here and ``vitac report DIR`` tabulates it
(:mod:`vitac.runtime.evaluation.report`; paper section IV-D classes). The label is the JSON
root attribute ``outcome_label`` of the episode file, written atomically through
:func:`vitac.runtime.episode.maintenance.update_episode`; the controller's own ``outcome``
attribute (what the software measured) is left as it was.
"""
from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Any

from vitac.runtime.episode.maintenance import update_episode
from vitac.runtime.episode.reader import Episode
from vitac.runtime.errors import EpisodeError, InputError
from vitac.runtime.evaluation.outcome import Outcome

__all__ = ["LABEL_ATTR", "write_outcome_label", "read_outcome_label"]

LABEL_ATTR = "outcome_label"


def write_outcome_label(path: str | Path, label: dict[str, Any]) -> dict[str, Any]:
    """Store ``label`` (``outcome`` required; ``completion_ratio``, ``notes``, ``labelled_by``
    optional) with a UTC ``labelled_at`` time; returns what was stored.

    Raises:
        InputError: ``outcome`` is not one of the paper's classes.
        EpisodeError: the file is not a complete episode file.
    """
    outcome = label.get("outcome")
    valid = [o.value for o in Outcome]
    if outcome not in valid:
        raise InputError("outcome", f"one of {valid}", repr(outcome))
    stored = {"outcome": outcome, "completion_ratio": label.get("completion_ratio"),
              "notes": str(label.get("notes", "")), "labelled_by": str(label.get("labelled_by", "")),
              "labelled_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    with update_episode(path) as f:
        f.attrs[LABEL_ATTR] = json.dumps(stored)
    return stored


def read_outcome_label(path: str | Path) -> dict[str, Any] | None:
    """The stored label of an episode file, or None when nobody labelled it.

    Raises:
        EpisodeError: the file is not a readable episode file, or the label is malformed.
    """
    path = Path(path)
    with Episode.open(path) as ep:  # one open: every checksum checked, the attribute read from it
        raw = ep.root_attrs.get(LABEL_ATTR)
    if raw is None:
        return None
    try:
        return json.loads(raw.decode() if isinstance(raw, bytes) else raw)
    except ValueError as exc:
        raise EpisodeError(path, f"attribute {LABEL_ATTR!r} is not JSON: {exc}") from None
