"""The simulator's ground truth at one instant: :class:`SimTruth` (what no sensor reports).

:class:`~vitac.runtime.sim.world.TracingWorld` computes it per servo step; episode files
store its numeric fields in their ``/sim`` group (:meth:`SimTruth.to_dict`) and trial
outcomes are classified from it. Lengths in [m], angles in [rad], pixels in [px].
"""
from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["COLLISION_KINDS", "SimTruth"]

#: Collision kinds a world can report (``SimTruth.collision``).
COLLISION_KINDS = ("gripper_gripper", "table_left", "table_right", "joint_limit",
                   "arm_arm", "body_left", "body_right")  # the last three: MuJoCo engine contacts


@dataclasses.dataclass(frozen=True)
class SimTruth:
    """Ground truth of the world at one instant (what no sensor reports).

    Attributes:
        time_s: sim time [s].
        object: preset name; kind: ``"1d"`` / ``"2d"``.
        arc_length_m: arc length ``s`` of the contact from ``p_0`` along the object [m].
        length_m: object length ``L`` [m].
        completion_true: ``s / L`` [-].
        contact_present: the object touches the sensing region (an imprint is rendered).
        offset_m: signed distance of the object's centre line from the pad centre, toward
            the finger opening (``+v``) [m].
        angle_rad: in-pad direction of the object w.r.t. ``+u`` in (-pi/2, pi/2] [rad].
        contact_uv_px: true contact pixel (2,) [px] of the tactile image (the visible
            imprint's centroid, see :func:`~vitac.runtime.sim.mechanics.imprint_centre`);
            NaN without contact.
        contact_pad_m: the same point in the pad frame ``(x, y)`` (2,) [m] (NaN without contact).
        contact_world: the same point in the world (3,) [m] (NaN without contact).
        p0: the fixed point (3,) [m].
        holding: the right gripper still holds the object.
        dropped: the object was lost before its end (slipped out of the sensing region, or a
            gripper opened).
        over_traced: the free end passed through the fingers (grasp lost at the end).
        collision: the first collision (one of :data:`COLLISION_KINDS`) or None.
        taut: the traced segment is taut (False after moving back toward ``p_0``).
        drift_m: accumulated 2D hem drift toward the finger opening [m].
        remaining_m: object length not yet pulled past the pad centre ``max(0, L - s_c)`` [m].
        event: why the grasp ended / what collided, in words ("" while all is well).
        snag_m: accumulated sudden shifts from snags along ``+v`` [m] (see
            :func:`~vitac.runtime.sim.layout.sample_snags`).
    """

    time_s: float
    object: str
    kind: str
    arc_length_m: float
    length_m: float
    completion_true: float
    contact_present: bool
    offset_m: float
    angle_rad: float
    contact_uv_px: np.ndarray
    contact_pad_m: np.ndarray
    contact_world: np.ndarray
    p0: np.ndarray
    holding: bool
    dropped: bool
    over_traced: bool
    collision: str | None
    taut: bool
    drift_m: float
    remaining_m: float
    event: str = ""
    snag_m: float = 0.0

    def to_dict(self) -> dict[str, float | np.ndarray]:
        """Numeric fields for an episode's ``/sim`` group (booleans as 0/1, collision as 0/1)."""
        out: dict[str, float | np.ndarray] = {}
        for k, v in dataclasses.asdict(self).items():
            if k in ("object", "kind", "event"):
                continue
            if k == "collision":
                out[k] = float(v is not None)
            elif isinstance(v, (bool, np.bool_)):
                out[k] = float(v)
            else:
                out[k] = v
        return out
