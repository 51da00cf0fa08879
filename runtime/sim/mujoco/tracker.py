"""Outcomes from the physical state of the MuJoCo scene: the :class:`~vitac.runtime.sim.truth.SimTruth`.

:class:`RodTruthTracker` reads, once per servo period, the rod's vertices, the right pad
frame, the contacts and the gripper openings, and keeps the grasp state:

- **contact**: the rod point closest to the pad centre ``c`` (exact point-segment distances
  over the polyline), in pad coordinates ``(a, b, n)`` along ``(e_u, e_v, e_n)``; it is in the
  pinch while ``|a| <= w/2``, ``|b| <= h/2`` (the sensing region) and ``|n| <= opening/2 + r +
  pinch_distance_m``. Its arc length ``s = (i + t) ds`` (vertex ``i``, fraction ``t`` of the
  segment) is the truth's ``arc_length_m``. While holding, the search is limited to the
  polyline within half the pad width + 15 mm of the arc held so far: material cannot jump
  through the pinch, and a fold of the heap passing near the pad is not the contact.
- **holding**: both right pads touched the object (a pinch) within the last
  ``hold_grace_s`` and the contact is in the sensing region. When it stops: **over-traced** if the free end had reached the pad (the
  contact was within one segment of ``L``, or the end vertex lies inside the sensing region's
  rectangle, ``|a| <= w/2`` and ``|b| <= h/2``), else **dropped**. Opening the left gripper wider than
  the object's thickness plus ``grip_clearance_m`` releases the end: dropped.
- **collision**: the first contact between a robot geom and the table (``table_left``/
  ``table_right``), the torso (``body_left``/``body_right``), the other arm
  (``gripper_gripper`` between the distal parts' pads, ``arm_arm`` otherwise), TCPs closer
  than ``gripper_distance_min_m`` (``gripper_gripper``, the distal pairs being excluded from
  contact), or a joint command outside the limits (``joint_limit``, reported by the
  environment). The first one is kept.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from vitac.runtime.sim.mujoco.config import MujocoConfig
from vitac.runtime.sim.mujoco.objects import RodSpec
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.sim.truth import SimTruth

__all__ = ["RodTruthTracker", "closest_on_polyline"]

#: How far past the sensing region's half width the contact is searched around the arc held
#: so far [m] (the rod slides < 2 mm per servo period at the 0.4 m/s limit).
_ARC_WINDOW_M = 0.015


def closest_on_polyline(points: np.ndarray, x: np.ndarray) -> tuple[int, float, np.ndarray]:
    """Closest point of the polyline ``points`` (N, 3) to ``x`` (3,): ``(segment i, fraction t, point)``."""
    a, b = points[:-1], points[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", x - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
    p = a + t[:, None] * ab
    i = int(np.argmin(np.einsum("ij,ij->i", p - x, p - x)))
    return i, float(t[i]), p[i]


class RodTruthTracker:
    """Grasp state and ground truth of one rod episode (module docstring).

    Args:
        spec: the rod.
        sim: shared simulator settings (pad, thresholds).
        engine: MuJoCo engine settings.
        geom_roles: geom id -> ``(role, arm)``: role one of ``table``, ``body``, ``link``,
            ``distal``, ``pad_right`` (the right gripper's pads).
        contact_flexes: ids of the object's flexes whose contacts with a right pad count as the pinch.
        contact_geoms: ids of the object's geoms (a rod's capsules) whose contacts do the same.
    """

    def __init__(self, spec: RodSpec, sim: SimConfig, engine: MujocoConfig, geom_roles: dict[int, tuple[str, str]],
                 contact_flexes: set[int], contact_geoms: set[int] = frozenset()):
        self.spec, self.sim, self.engine = spec, sim, engine
        self.roles, self.flexes = geom_roles, {int(f) for f in contact_flexes}
        self.object_geoms = {int(g) for g in contact_geoms}
        self.reset(np.zeros(3), 0.0, staged=False)

    def reset(self, p0: np.ndarray, arc_m: float, staged: bool) -> None:
        """A new episode: holding (or waiting for the grasp when ``staged``), no collision."""
        self.holding, self.dropped, self.over_traced = not staged, False, False
        self.staged = bool(staged)
        self.collision: str | None = None
        self.event = "waiting for the grasp" if staged else ""
        self.last_contact_s = 0.0
        self.arc_m = float(arc_m)
        self.p0 = np.asarray(p0, dtype=float).copy()
        self.pad_contact = False
        self._truth: SimTruth | None = None
        self._geo = (math.nan, math.nan, math.nan, math.nan, False)

    def grasped(self, time_s: float) -> None:
        """The staged object was grasped now."""
        self.staged, self.holding, self.event = False, True, ""
        self.last_contact_s = float(time_s)

    def report_collision(self, kind: str, message: str) -> None:
        """Keep the first collision."""
        if self.collision is None:
            self.collision, self.event = kind, message
            self._truth = None

    def _contacts(self, model: Any, data: Any) -> None:
        self.pad_contact = False
        pads: set[int] = set()
        for c in data.contact[:data.ncon]:
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            o1 = int(c.flex[0]) in self.flexes or g1 in self.object_geoms
            o2 = int(c.flex[1]) in self.flexes or g2 in self.object_geoms
            if o1 or o2:
                g = g1 if o2 else g2
                if self.roles.get(g, ("", ""))[0] == "pad_right":
                    pads.add(g)
                continue
            if self.collision is not None or c.dist > 0:
                continue
            r1, r2 = self.roles.get(g1), self.roles.get(g2)
            if r1 is None or r2 is None:
                continue
            (k1, a1), (k2, a2) = sorted([r1, r2])
            robot = {"link", "distal", "pad_right", "pad_left"}
            if k1 in robot and k2 == "table" or k2 in robot and k1 == "table":
                arm = a1 if k1 != "table" else a2
                self.report_collision(f"table_{arm}", f"{arm} arm ({model.geom(g1).name}, {model.geom(g2).name}) "
                                      f"touches the table at z = {c.pos[2] * 1e3:.1f} mm")
            elif "body" in (k1, k2):
                arm = a2 if k1 == "body" else a1
                self.report_collision(f"body_{arm}", f"{arm} arm ({model.geom(g1).name}, {model.geom(g2).name}) "
                                      f"touches the torso")
            elif a1 != a2 and k1 in robot and k2 in robot:
                kind = "gripper_gripper" if {k1, k2} <= {"distal", "pad_right", "pad_left"} else "arm_arm"
                self.report_collision(kind, f"arms collide: {model.geom(g1).name} touches {model.geom(g2).name}")
        self.pad_contact = len(pads) >= 2  # a pinch: the object touches both right finger pads

    def update(self, model: Any, data: Any, rod_points: np.ndarray, pad_to_world: np.ndarray,
               tcp: dict[str, np.ndarray], openings: np.ndarray) -> None:
        """Read the physical state after a servo period (module docstring)."""
        self._truth = None
        self._contacts(model, data)
        sim, spec = self.sim, self.spec
        t = float(data.time)
        dist = float(np.linalg.norm(tcp["left"][:3, 3] - tcp["right"][:3, 3]))
        if dist < sim.gripper_distance_min_m:
            self.report_collision("gripper_gripper", f"grippers {dist * 1e3:.1f} mm apart "
                                  f"(< {sim.gripper_distance_min_m * 1e3:.1f} mm)")
        origin, rot = pad_to_world[:3, 3], pad_to_world[:3, :3]
        lo = 0
        if self.holding and not self.staged:
            # material cannot jump through the pinch: search near the arc held so far, so a fold
            # of the heap passing near the pad is not taken for the contact
            window = 0.5 * sim.pad.width_m + _ARC_WINDOW_M
            lo = max(0, int(math.floor((self.arc_m - window) / spec.spacing_m)))
            hi = min(len(rod_points), int(math.ceil((self.arc_m + window) / spec.spacing_m)) + 2)
            rod_window = rod_points[lo:hi] if hi - lo >= 2 else rod_points
            lo = lo if hi - lo >= 2 else 0
        else:
            rod_window = rod_points
        i, frac, p = closest_on_polyline(rod_window, origin)
        i += lo
        a, b, n = rot.T @ (p - origin)
        tangent = rod_points[i + 1] - rod_points[i]
        tu, tv = float(tangent @ rot[:, 0]), float(tangent @ rot[:, 1])
        angle = math.atan2(tv, tu)
        if angle > math.pi / 2:
            angle -= math.pi
        elif angle <= -math.pi / 2:
            angle += math.pi
        half_w, half_h = 0.5 * sim.pad.width_m, 0.5 * sim.pad.height_m
        in_pinch = (abs(a) <= half_w and abs(b) <= half_h
                    and abs(n) <= 0.5 * openings[1] + spec.radius_m + self.engine.pinch_distance_m)
        s = float(np.clip(spec.arc_of_vertex(i + frac), 0.0, spec.preset.length_m))
        self._geo = (float(a), float(b), angle, s, in_pinch)
        if self.staged or not self.holding:
            return
        self.p0 = tcp["left"][:3, 3].copy()
        limit = spec.preset.thickness_m + sim.grip_clearance_m
        if openings[0] > limit:
            self._lose(False, f"left gripper opened to {openings[0] * 1e3:.1f} mm (> {limit * 1e3:.1f} mm): end released")
            return
        if self.pad_contact and in_pinch:
            self.last_contact_s = t
            self.arc_m = s
        elif t - self.last_contact_s > self.engine.hold_grace_s:
            end = rot.T @ (rod_points[-1] - origin)   # the free end in pad coordinates
            end_in_pad = abs(end[0]) <= half_w and abs(end[1]) <= half_h
            passed = self.arc_m >= spec.preset.length_m - spec.spacing_m or end_in_pad
            why = ("free end passed through the fingers" if passed else
                   f"object left the pinch (no pad contact for {t - self.last_contact_s:.2f} s; "
                   f"offset {b * 1e3:.1f} mm, normal {n * 1e3:.1f} mm)")
            self._lose(passed, why)

    def _lose(self, over: bool, message: str) -> None:
        self.holding = False
        self.over_traced, self.dropped = over, not over
        self.event = message

    def truth(self, time_s: float, pad_to_world: np.ndarray) -> SimTruth:
        """The ground truth now."""
        if self._truth is not None and self._truth.time_s == time_s:
            return self._truth
        pr, pad = self.spec.preset, self.sim.pad
        a, b, angle, s, in_pinch = self._geo
        present = bool(self.holding and self.pad_contact and in_pinch)
        nan2 = np.full(2, np.nan)
        ab = np.array([a, b]) if present else nan2
        uv = ab * pad.p2m + pad.centre_px if present else nan2
        world = pad_to_world[:3, 3] + a * pad_to_world[:3, 0] + b * pad_to_world[:3, 1] if present else np.full(3, np.nan)
        arc = self.arc_m
        taut = True
        if present:
            taut = float(np.linalg.norm(world - self.p0)) >= 0.97 * arc
        self._truth = SimTruth(
            time_s=time_s, object=pr.name, kind=pr.kind, arc_length_m=arc, length_m=pr.length_m,
            completion_true=arc / pr.length_m, contact_present=present, offset_m=b, angle_rad=angle,
            contact_uv_px=uv, contact_pad_m=ab, contact_world=world, p0=self.p0.copy(), holding=self.holding,
            dropped=self.dropped, over_traced=self.over_traced, collision=self.collision, taut=taut, drift_m=0.0,
            remaining_m=max(0.0, pr.length_m - arc), event=self.event, snag_m=0.0)
        return self._truth
