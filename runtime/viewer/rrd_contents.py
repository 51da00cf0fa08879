"""Reading a saved recording back with Rerun's own reader: entity -> rows, per timeline.

``rerun.chunk.RrdReader`` streams the chunks of an ``.rrd`` file; this gathers them per entity
path into :class:`EntityRows` (the timeline values and the component columns of every row,
sorted by the ``frame`` timeline), for checks (the tests) and scripts (docs/viewer.md). Static rows (``static=True``) are kept apart in :attr:`EntityRows.static`.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.errors import InputError
from vitac.runtime.viewer.entities import FRAME_TIMELINE

__all__ = ["EntityRows", "read_rrd"]


@dataclasses.dataclass
class EntityRows:
    """The rows of one entity path.

    Attributes:
        path: the entity path (``cameras/top``, without the leading ``/``).
        timelines: timeline name -> ``(N,)`` values (``frame``: int; ``time``: int [ns]).
        components: column name (``Scalars:scalars``, ``Points2D:positions``) -> N Python values.
        static: component column -> the static value(s) logged, when any.
    """

    path: str
    timelines: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    components: dict[str, list[Any]] = dataclasses.field(default_factory=dict)
    static: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(next(iter(self.timelines.values()))) if self.timelines else 0

    def times_s(self, timeline: str = "time") -> np.ndarray:
        """``(N,)`` a duration timeline in [s]."""
        return np.asarray(self.timelines[timeline], float) * 1e-9

    def column(self, name: str) -> list[Any]:
        """One component column; InputError naming the entity and the columns it has."""
        if name not in self.components:
            raise InputError(f"{self.path} column", f"one of {sorted(self.components)}", repr(name))
        return self.components[name]


def _value(v: Any) -> Any:
    return v.as_py() if hasattr(v, "as_py") else v


def read_rrd(path: str | Path) -> dict[str, EntityRows]:
    """Every entity of the first recording in an ``.rrd`` file, rows sorted by ``frame``.

    Raises:
        ViewerUnavailable: rerun-sdk is missing. InputError: the file does not exist.
    """
    from vitac.runtime.viewer.sdk import import_rerun

    import_rerun()
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise InputError("rrd file", "an existing .rrd file", repr(str(path)))
    out: dict[str, EntityRows] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        entity = chunk.entity_path.lstrip("/")
        rows = out.setdefault(entity, EntityRows(entity))
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if not n.startswith("rerun.")]
        if chunk.is_static:
            for n in names:
                rows.static[n] = _value(batch.column(n)[0])
            continue
        timelines = set(chunk.timeline_names)
        for n in names:
            if n in timelines:  # sequence, duration [ns] or timestamp [ns]: all int64 underneath
                values = np.asarray(batch.column(n).cast("int64").to_numpy(zero_copy_only=False), np.int64)
                rows.timelines[n] = np.concatenate([rows.timelines.get(n, np.zeros(0, np.int64)), values])
            else:
                rows.components.setdefault(n, []).extend(batch.column(n).to_pylist())
    for rows in out.values():  # chunks arrive in any order: sort every column by frame
        if FRAME_TIMELINE in rows.timelines and len(rows):
            order = np.argsort(rows.timelines[FRAME_TIMELINE], kind="stable")
            rows.timelines = {k: v[order] for k, v in rows.timelines.items()}
            rows.components = {k: [v[i] for i in order] for k, v in rows.components.items()
                               if len(v) == len(order)}
    return out
