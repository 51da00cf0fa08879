"""Seeded initial layout of the object: true direction, fixed point, start offset, crumpled heap.

The traced segment runs from ``p_0`` along a *true* direction that deviates from the
nominal one by a seeded yaw (about world ``z``) and pitch (rise/fall), so a gripper moving
straight along the nominal direction drifts off-centre in the finger and must be corrected
from tactile feedback (the point of the paper's centre loss, section IV-C). The untraced
part lies crumpled on the black pad as a seeded smooth random walk (the heap); as the
gripper pulls the object out, the heap is consumed from its start, the free end last.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from vitac.runtime.sim.objects import ObjectPreset
from vitac.runtime.sim.sim_config import SimConfig

__all__ = ["ObjectLayout", "sample_layout", "sample_snags", "HEAP_STEP_M"]

#: spacing of the heap polyline's vertices along the object in [m].
HEAP_STEP_M = 0.004


@dataclasses.dataclass(frozen=True)
class ObjectLayout:
    """One episode's seeded arrangement of the object.

    Attributes:
        p0: the fixed point ``p_0`` (left TCP) in the world (3,) [m].
        direction: unit true direction of the taut segment (3,) [-].
        nominal_direction: unit nominal tracing direction (3,) [-].
        yaw_rad: yaw of ``direction`` from the nominal about world ``z`` [rad].
        pitch_rad: rise (+) / fall (-) of ``direction`` [rad].
        start_offset_m: initial offset of the object in the right finger along ``v`` [m].
        heap_xy: crumpled heap on the table, (N, 2) world ``(x, y)`` [m] at arc lengths
            ``heap_arc`` (N,) [m] from ``p_0``; the last vertex is the free end.
        heap_arc: arc length of each heap vertex (N,) [m].
    """

    p0: np.ndarray
    direction: np.ndarray
    nominal_direction: np.ndarray
    yaw_rad: float
    pitch_rad: float
    start_offset_m: float
    heap_xy: np.ndarray
    heap_arc: np.ndarray

    def heap_point(self, arc_m: float) -> np.ndarray:
        """Table point (2,) [m] of the heap at arc length ``arc_m`` (clamped to the heap)."""
        i = np.clip(np.searchsorted(self.heap_arc, arc_m), 1, len(self.heap_arc) - 1)
        a0, a1 = self.heap_arc[i - 1], self.heap_arc[i]
        w = float(np.clip((arc_m - a0) / (a1 - a0), 0.0, 1.0))
        return (1 - w) * self.heap_xy[i - 1] + w * self.heap_xy[i]


def _rotate_direction(nominal: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """``nominal`` turned by ``yaw`` about world z, then tilted by ``pitch`` up (+) or down (-)."""
    c, s = math.cos(yaw), math.sin(yaw)
    h = np.array([c * nominal[0] - s * nominal[1], s * nominal[0] + c * nominal[1], 0.0])
    hn = np.linalg.norm(h)
    h = h / hn if hn > 1e-9 else np.array([0.0, -1.0, 0.0])
    d = math.cos(pitch) * h + math.sin(pitch) * np.array([0.0, 0.0, 1.0])
    return d / np.linalg.norm(d)


def sample_layout(preset: ObjectPreset, config: SimConfig, rng: np.random.Generator) -> ObjectLayout:
    """Draw one layout for ``preset`` from ``rng`` (deterministic for a seeded generator)."""
    nominal = np.asarray(config.nominal_direction, dtype=float)
    nominal = nominal / np.linalg.norm(nominal)
    p0 = np.asarray(config.p0_m, dtype=float) + rng.uniform(-1, 1, 3) * config.p0_jitter_m
    yaw = float(rng.uniform(-1, 1) * config.yaw_deviation_max_rad)
    pitch = float(rng.uniform(-1, 1) * config.pitch_deviation_max_rad)
    direction = _rotate_direction(nominal, yaw, pitch)
    start_offset = float(rng.uniform(-1, 1) * config.start_offset_max_m)

    # Heap: a smooth random walk whose heading is pulled back toward a seeded centre, so the
    # untraced part lies crumpled ("stacked") within a few heap_spread of it.
    x0, x1, y0, y1 = config.pad_rect_m
    along = 0.55 * preset.length_m
    beyond = np.array([config.heap_beyond_m, 0.0])  # on the far side of the grippers' path
    centre = p0[:2] + along * direction[:2] + beyond + rng.uniform(-1, 1, 2) * 0.5 * config.heap_spread_m
    centre = np.clip(centre, [x0 + 0.06, y0 + 0.06], [x1 - 0.06, y1 - 0.06])
    spread = config.heap_spread_m * (1.0 + 1.5 * preset.fabric_width_m)
    n = max(8, int(math.ceil(preset.length_m / HEAP_STEP_M)) + 1)
    arc = np.linspace(0.0, preset.length_m, n)
    xy = np.empty((n, 2))
    xy[0] = centre + rng.normal(0, 0.5, 2) * spread
    heading = float(rng.uniform(-math.pi, math.pi))
    turn_rate = 0.0
    step = arc[1] - arc[0]
    for i in range(1, n):
        to_centre = centre - xy[i - 1]
        dist = float(np.linalg.norm(to_centre))
        turn_rate = 0.85 * turn_rate + rng.normal(0, 0.15)
        if dist > spread:
            desired = math.atan2(to_centre[1], to_centre[0])
            err = (desired - heading + math.pi) % (2 * math.pi) - math.pi
            turn_rate += 0.25 * err
        heading += turn_rate * step / 0.01
        xy[i] = xy[i - 1] + step * np.array([math.cos(heading), math.sin(heading)])
    xy = np.clip(xy, [x0 + 0.01, y0 + 0.01], [x1 - 0.01, y1 - 0.01])
    return ObjectLayout(p0=p0, direction=direction, nominal_direction=nominal, yaw_rad=yaw, pitch_rad=pitch,
                        start_offset_m=start_offset, heap_xy=xy, heap_arc=arc)


def sample_snags(preset: ObjectPreset, config: SimConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Seeded snags along the object: arc positions (K,) [m] and sudden shifts (K,) [m].

    Where the object's texture or a kink catches in the fingers, it jumps across the finger
    as it is pulled through (the paper's "interaction-induced disturbances", section V-D).
    Snags are a Poisson process along the arc length with ``snag_rate_per_m * friction``
    events per metre; each shifts the object along the pad's ``v`` by a zero-mean normal
    amount of std ``snag_shift_std_m``.
    """
    rate = config.snag_rate_per_m * preset.friction
    start, end = config.start_arc_length_m, preset.length_m
    n = int(rng.poisson(rate * max(0.0, end - start)))
    arcs = np.sort(rng.uniform(start, end, n))
    shifts = rng.normal(0.0, config.snag_shift_std_m, n)
    return arcs, shifts
