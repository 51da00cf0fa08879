"""Reading a MuJoCo flex cloth of :mod:`~vitac.runtime.sim.mujoco.cloth` back from ``MjData``.

The hem is the flex ``<name>_hem`` (column 0 of the grid, ordered from the held corner at
``p_0`` to the free end); arc lengths are *material* arc lengths measured on the flat rest
shape, so stretch does not change which material point a value names.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from vitac.runtime.errors import InputError, SimError, describe_array

__all__ = ["hem_body_ids", "hem_points", "hem_rest_arc", "hem_arc_length", "hem_free_end", "hem_length",
           "cloth_points"]


def _flex_id(model: Any, name: str) -> int:
    import mujoco

    f = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, name)
    if f < 0:
        raise SimError(f"the model has no flex {name!r}; build it with cloth_sections()")
    return f


def hem_body_ids(model: Any, name: str = "cloth") -> np.ndarray:
    """Body ids of the hem edge's vertices, from the held corner to the free end (n_along,)."""
    f = _flex_id(model, f"{name}_hem")
    adr, num = int(model.flex_vertadr[f]), int(model.flex_vertnum[f])
    return np.asarray(model.flex_vertbodyid[adr: adr + num], dtype=int)


def hem_points(model: Any, data: Any, name: str = "cloth") -> np.ndarray:
    """The hem edge's vertex positions (n_along, 3) [m], ordered from ``p_0`` to the free end."""
    return np.array(data.xpos[hem_body_ids(model, name)])


def cloth_points(model: Any, data: Any, name: str = "cloth") -> np.ndarray:
    """Positions of all cloth vertices (n_vertices, 3) [m], vertex ``k`` at row ``k``."""
    return np.array(data.xpos[_flex_bodies(model, name)])


def _flex_bodies(model: Any, name: str) -> np.ndarray:
    f = _flex_id(model, name)
    adr, num = int(model.flex_vertadr[f]), int(model.flex_vertnum[f])
    return np.asarray(model.flex_vertbodyid[adr: adr + num], dtype=int)


def hem_rest_arc(model: Any, name: str = "cloth") -> np.ndarray:
    """Material arc length of each hem vertex from ``p_0`` in the flat rest shape (n_along,) [m]."""
    rest = model.body_pos[hem_body_ids(model, name)]
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(rest, axis=0), axis=1))])


def hem_length(model: Any, data: Any, name: str = "cloth") -> float:
    """Current length of the hem polyline [m] (``L`` at rest; more when stretched)."""
    return float(np.linalg.norm(np.diff(hem_points(model, data, name), axis=0), axis=1).sum())


def hem_arc_length(model: Any, data: Any, point: np.ndarray, name: str = "cloth") -> float:
    """Material arc length [m] from ``p_0`` of the hem point nearest ``point`` (3,) [m].

    The point is projected onto the nearest segment of the current hem polyline; the result
    is the rest arc of the segment's start plus the projection's fraction of its rest length
    (so stretch does not change which material point it names).

    Raises:
        InputError: ``point`` is not a finite (3,) array.
    """
    p = np.asarray(point, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise InputError("point", "finite (3,) [m]", describe_array(p))
    h = hem_points(model, data, name)
    a, b = h[:-1], h[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
    i = int(np.argmin(dist))
    arc = hem_rest_arc(model, name)
    return float(arc[i] + t[i] * (arc[i + 1] - arc[i]))


def hem_free_end(model: Any, data: Any, name: str = "cloth") -> np.ndarray:
    """Position of the hem's free end (the last hem vertex) (3,) [m]."""
    return hem_points(model, data, name)[-1]
