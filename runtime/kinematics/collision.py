"""Capsule collision model of the YuMi: clearances of a joint configuration, arm to arm, torso and table.

The bundled URDF carries no collision geometry, so the links are bounded here by capsules
(a segment swept by a sphere). Each segment joins a link's joint origin to the next joint's
origin, both from ``shared/reference/yumi-kinematics.md`` (the figures of the URDF). The
radii are assumptions, because the reference gives no link dimensions: the offsets across
a link (27-42 mm) give a lower bound for the housing around each axis, and the wrist and
gripper radii are capped by what the project already treats as legal, the two grippers
side by side with 50 mm between the TCPs (``min_tcp_separation_m``; the simulator's
gripper contact is at 45 mm), which must keep ``collision_margin_m``.

Per arm (``{side}`` = ``l``/``r``; the names get ``left_``/``right_``), in the frame named:

=========== ================== =================================== ====== =====================================
capsule     frame              segment a -> b [m]                  r [m]  source / assumption
=========== ================== =================================== ====== =====================================
``link_1``  ``yumi_link_1_*``  (0, 0, 0) -> (0.03, 0, 0.1)         0.050  to joint 2's origin; shoulder ~100 mm
``link_2``  ``yumi_link_2_*``  (0, 0, 0) -> (-0.03, 0.17283, 0)    0.050  to joint 7's origin; upper arm
``link_3``  ``yumi_link_3_*``  (0, 0, 0) -> (-0.04188, 0, 0.07873) 0.045  to joint 3's origin; elbow
``link_4``  ``yumi_link_4_*``  (0, 0, 0) -> (0.0405, 0.16461, 0)   0.040  to joint 4's origin; forearm ~80 mm
``link_5``  ``yumi_link_5_*``  (0, 0, 0) -> (-0.027, 0, 0.10039)   0.035  to joint 5's origin; forearm end
``link_6``  ``yumi_link_6_*``  (0, 0, 0) -> (0.027, 0.029, 0)      0.030  to joint 6's origin; wrist
``gripper`` ``gripper_*_base`` (0, 0, 0) -> (0, 0, 0.08)           0.035  smart-gripper housing below the fingers
``fingers`` ``gripper_*_base`` (0, 0, 0.08) -> (0, 0, 0.130)       0.015  to the TCP (0.130, reference); the
                                                                          round end reaches the fingertips, 15
                                                                          mm beyond (the simulator's
                                                                          ``fingertip_length_m``, the pads' edge)
=========== ================== =================================== ====== =====================================

Fixed in the base frame: ``body``, the torso, the base z axis from the body frame (z = 0.10,
reference) to shoulder height (z = 0.515, the joint 1 origins), radius 0.090 m = the
distance of the joint 1 origins (0.05355, +-0.0725) from that axis, so that its surface
passes through the shoulder mounts. The table: the plane ``z = table_z_m`` (the URDF's
"table surface at z = 0"; ``workspace_min_m`` z = 0).

Pairs (:data:`DEFAULT_PAIRS`): every left capsule against every right one except the
distal ones against each other (``link_6``, ``gripper``, ``fingers`` of both arms): at the
tracing start the grippers pinch the object 60 mm apart, closer than round capsules allow
(the gripper is flat, about 45 mm across in the pinching direction), so that pair is the
TCP separation guard's. Every arm capsule against ``body`` except ``link_1`` (mounted on
it). Every arm capsule against the table. Links of one arm are not checked against each
other. Smallest clearances at ``READY_POSTURE``: 45 mm (the two ``link_1``, constant), 50
mm (``link_2`` vs ``body``); at the simulator's tracing starts: 18-19 mm (left ``link_5``
vs right ``gripper``).

Clearance of two capsules = the exact segment-segment distance minus both radii; of a
capsule and the table = ``min(z_a, z_b) - r - table_z_m``; negative = penetration.
:meth:`CollisionModel.check` computes them with Pinocchio's collision library coal (one
``computeDistances`` call over the pairs, C++) when it is installed (it comes with the
``pin`` wheels), else with :func:`segment_distances` in numpy (closest points with
clamping, Ericson, *Real-Time Collision Detection* 5.1.9); :meth:`CollisionModel.clearances`
(every pair) always in numpy. The tests check that the two agree.

Threads: the model has its own Pinocchio ``Data`` and lock (one instance may be shared).
"""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pinocchio as pin

from vitac.runtime.errors import InputError, KinematicsError
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS

__all__ = ["Capsule", "ARM_CAPSULES", "BODY_CAPSULES", "DEFAULT_PAIRS", "TABLE", "CollisionReport",
           "CollisionModel", "segment_distances"]

#: Name of the table plane in pairs.
TABLE = "table"


@dataclasses.dataclass(frozen=True)
class Capsule:
    """A segment ``a -> b`` [m] in ``frame`` swept by a sphere of ``radius_m`` [m].

    ``frame`` is a URDF frame name (``{side}`` is replaced by ``l``/``r`` for arm capsules).
    """

    name: str
    frame: str
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius_m: float

    def __post_init__(self):
        length = float(np.linalg.norm(np.subtract(self.b, self.a)))
        if not (length > 1e-6 and self.radius_m > 0.0):
            raise InputError(f"capsule {self.name!r}", "a segment longer than 1 um and a radius > 0",
                             f"length {length} m, radius {self.radius_m} m")


#: One arm's capsules (module docstring); the name gets the arm's prefix (``left_link_4``).
ARM_CAPSULES: tuple[Capsule, ...] = (
    Capsule("link_1", "yumi_link_1_{side}", (0.0, 0.0, 0.0), (0.03, 0.0, 0.1), 0.050),
    Capsule("link_2", "yumi_link_2_{side}", (0.0, 0.0, 0.0), (-0.03, 0.17283, 0.0), 0.050),
    Capsule("link_3", "yumi_link_3_{side}", (0.0, 0.0, 0.0), (-0.04188, 0.0, 0.07873), 0.045),
    Capsule("link_4", "yumi_link_4_{side}", (0.0, 0.0, 0.0), (0.0405, 0.16461, 0.0), 0.040),
    Capsule("link_5", "yumi_link_5_{side}", (0.0, 0.0, 0.0), (-0.027, 0.0, 0.10039), 0.035),
    Capsule("link_6", "yumi_link_6_{side}", (0.0, 0.0, 0.0), (0.027, 0.029, 0.0), 0.030),
    Capsule("gripper", "gripper_{side}_base", (0.0, 0.0, 0.0), (0.0, 0.0, 0.08), 0.035),
    Capsule("fingers", "gripper_{side}_base", (0.0, 0.0, 0.08), (0.0, 0.0, 0.13), 0.015),
)

#: Capsules fixed in the base frame ("world").
BODY_CAPSULES: tuple[Capsule, ...] = (
    Capsule("body", "world", (0.0, 0.0, 0.10), (0.0, 0.0, 0.515), 0.090),
)

_DISTAL = ("link_6", "gripper", "fingers")


def _default_pairs() -> tuple[tuple[str, str], ...]:
    names = [c.name for c in ARM_CAPSULES]
    pairs = [(f"left_{a}", f"right_{b}") for a in names for b in names if not (a in _DISTAL and b in _DISTAL)]
    pairs += [(f"{arm}_{a}", "body") for arm in ARMS for a in names if a != "link_1"]
    pairs += [(f"{arm}_{a}", TABLE) for arm in ARMS for a in names]
    return tuple(pairs)


#: The pairs :class:`CollisionModel` checks by default (module docstring).
DEFAULT_PAIRS: tuple[tuple[str, str], ...] = _default_pairs()


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """(n,) distances [m] between segments ``p1 -> q1`` and ``p2 -> q2``, each (3, n) [m] (coordinates first).

    Exact closest points with clamping to both segments (Ericson 5.1.9): ``s`` on the first
    segment from the unconstrained closest points of the two lines (any ``s`` for parallel
    segments), clamped; ``t`` the closest point of the second segment to it, clamped; then
    ``s`` again, the closest point of the first segment to that. Segments must have a
    non-zero length (:class:`Capsule` checks it).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    v = np.stack((d1, d2, r))                                   # (3 vectors, 3, n)
    g = np.einsum("aki,bki->abi", v, v)                         # (3, 3, n) Gram matrix of d1, d2, r
    a, b, c, e, f = g[0, 0], g[0, 1], g[0, 2], g[1, 1], g[1, 2]
    denom = np.maximum(a * e - b * b, 1e-300)
    s = np.minimum(np.maximum((b * f - c * e) / denom, 0.0), 1.0)
    t = np.minimum(np.maximum((b * s + f) / e, 0.0), 1.0)
    s = np.minimum(np.maximum((b * t - c) / a, 0.0), 1.0)
    diff = r + d1 * s - d2 * t
    return np.sqrt(np.einsum("ki,ki->i", diff, diff))


@dataclasses.dataclass(frozen=True)
class CollisionReport:
    """The smallest clearance of one configuration.

    Attributes:
        distance_m: smallest clearance over the checked pairs [m] (negative = penetration).
        pair: the pair with that clearance, e.g. ``("left_link_5", "right_link_4")`` or
            ``("right_fingers", "table")``.
    """

    distance_m: float
    pair: tuple[str, str]


class CollisionModel:
    """Capsule clearances of the YuMi at joint positions ``q`` (module docstring).

    Args:
        kinematics: a :class:`~vitac.runtime.kinematics.yumi_kinematics.YumiKinematics` (its
            per-arm Pinocchio models give the link frames).
        table_z_m: height of the table plane in the base frame [m].
        pairs: the pairs to check (capsule names, or :data:`TABLE`); default :data:`DEFAULT_PAIRS`.
        backend: ``auto`` (coal when importable, else numpy), ``coal`` or ``numpy`` for
            :meth:`check` (:attr:`backend` says which is in use).

    Raises:
        KinematicsError: a capsule's frame is not in the robot description, or ``coal`` asked
            for and not installed.
        InputError: a pair names an unknown capsule, or an unknown backend.
    """

    def __init__(self, kinematics, table_z_m: float = 0.0, pairs: tuple[tuple[str, str], ...] | None = None,
                 backend: str = "auto"):
        if backend not in ("auto", "coal", "numpy"):
            raise InputError("backend", "'auto', 'coal' or 'numpy'", repr(backend))
        self.table_z_m = float(table_z_m)
        self._lock = threading.Lock()
        names: list[str] = []
        radius: list[float] = []
        # per arm: (model, data, data.oMi, its q in the (14,) vector, the joints carrying capsules,
        #           capsule -> index in those, (k, 2, 4) homogeneous endpoints in that joint's frame)
        self._arms: list[tuple] = []
        for arm in ARMS:
            chain = kinematics.arm_chain(arm)
            model = chain.model
            joints, ends_h = [], []
            for cap in ARM_CAPSULES:
                frame = cap.frame.format(side=arm[0])
                if not model.existFrame(frame):
                    raise KinematicsError(f"collision capsule {arm}_{cap.name}: the robot description has no frame "
                                          f"{frame!r}")
                fr = model.frames[model.getFrameId(frame)]
                ends = np.array([cap.a, cap.b], dtype=float)
                ends = ends @ fr.placement.rotation.T + fr.placement.translation   # in the parent joint's frame
                joints.append(fr.parentJoint)
                ends_h.append(np.hstack([ends, np.ones((2, 1))]))
                names.append(f"{arm}_{cap.name}")
                radius.append(cap.radius_m)
            unique = sorted(set(joints))
            data = model.createData()
            self._arms.append((model, data, data.oMi, np.asarray(chain.index), unique,
                               np.array([unique.index(j) for j in joints]), np.array(ends_h)))
        fixed = np.array([[c.a, c.b] for c in BODY_CAPSULES], dtype=float).reshape(-1, 2, 3)
        names += [c.name for c in BODY_CAPSULES]
        radius += [c.radius_m for c in BODY_CAPSULES]
        self._fixed = fixed
        self.names: tuple[str, ...] = tuple(names)
        self._radius = np.array(radius)
        self.pairs: tuple[tuple[str, str], ...] = tuple(pairs if pairs is not None else DEFAULT_PAIRS)
        index = {n: k for k, n in enumerate(names)}
        seg_i, seg_j, plane_i, self._seg_pairs, self._plane_pairs = [], [], [], [], []
        for a, b in self.pairs:
            for n in (a, b):
                if n != TABLE and n not in index:
                    raise InputError("pairs", f"capsule names among {list(names)} or {TABLE!r}", repr(n))
            if TABLE in (a, b):
                other = b if a == TABLE else a
                if other == TABLE:
                    raise InputError("pairs", "at most one 'table' per pair", repr((a, b)))
                plane_i.append(index[other])
                self._plane_pairs.append((a, b))
            else:
                seg_i.append(index[a])
                seg_j.append(index[b])
                self._seg_pairs.append((a, b))
        self._seg_i, self._seg_j = np.array(seg_i, dtype=int), np.array(seg_j, dtype=int)
        self._plane_i = np.array(plane_i, dtype=int)
        self._seg_r = self._radius[self._seg_i] + self._radius[self._seg_j]
        self._plane_r = self._radius[self._plane_i]
        si, sj, pi = self._seg_i, self._seg_j, self._plane_i     # columns of segments(q).reshape(3, -1)
        self._gather = np.concatenate([2 * si, 2 * si + 1, 2 * sj, 2 * sj + 1, 2 * pi, 2 * pi + 1])
        pos = {p: k for k, p in enumerate(self.pairs)}
        if len(pos) != len(self.pairs):
            raise InputError("pairs", "each pair once", repr(self.pairs))
        # position in self.pairs of each entry of (segment pairs, plane pairs)
        self._order = np.array([pos[p] for p in self._seg_pairs + self._plane_pairs], dtype=int)
        self._coal = None
        if backend != "numpy":
            try:
                import coal  # noqa: F401  (Pinocchio's collision library; bundled with the pin wheels)
            except ImportError:
                if backend == "coal":
                    raise KinematicsError("collision backend 'coal' asked for, but coal is not installed") from None
            else:
                self._coal = self._build_coal(kinematics, coal)
        #: ``coal`` (one Pinocchio ``computeDistances`` call per check) or ``numpy``.
        self.backend = "coal" if self._coal is not None else "numpy"

    def _build_coal(self, kinematics, coal) -> tuple:
        """The same capsules and pairs as a Pinocchio GeometryModel on the full (two-arm) model."""
        full = pin.buildModelFromUrdf(str(kinematics.urdf))
        names = [kinematics.config.urdf_joint_names.get(n, n) for n in ARM_JOINT_NAMES]
        iq = np.array([full.joints[full.getJointId(n)].idx_q for n in names])
        geom = pin.GeometryModel()
        gid = {}
        caps = [(f"{arm}_{c.name}", c.frame.format(side=arm[0]), c) for arm in ARMS for c in ARM_CAPSULES]
        caps += [(c.name, c.frame, c) for c in BODY_CAPSULES]
        for name, frame, cap in caps:
            if frame == "world" and not full.existFrame(frame):
                joint, placement = 0, pin.SE3.Identity()
            else:
                fr = full.frames[full.getFrameId(frame)]
                joint, placement = fr.parentJoint, fr.placement
            a, b = placement.act(np.array(cap.a, float)), placement.act(np.array(cap.b, float))
            u = (b - a) / np.linalg.norm(b - a)
            helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            x = np.cross(helper, u)
            x /= np.linalg.norm(x)
            rot = np.column_stack([x, np.cross(u, x), u])          # local z along the segment
            shape = coal.Capsule(cap.radius_m, float(np.linalg.norm(b - a)))    # (radius, full length)
            gid[name] = geom.addGeometryObject(pin.GeometryObject(name, joint, pin.SE3(rot, 0.5 * (a + b)), shape))
        gid[TABLE] = geom.addGeometryObject(pin.GeometryObject(
            TABLE, 0, pin.SE3.Identity(), coal.Halfspace(np.array([0.0, 0.0, 1.0]), self.table_z_m)))
        for a, b in self.pairs:
            geom.addCollisionPair(pin.CollisionPair(gid[a], gid[b]))
        # Pinocchio orders a pair (first < second); the names stay as self.pairs has them
        return full, full.createData(), geom, pin.GeometryData(geom), iq, pin.neutral(full)

    def segments(self, q: np.ndarray) -> np.ndarray:
        """(3, n_capsules, 2) capsule segment endpoints ``a``, ``b`` in the base frame [m] at ``q`` (14,) [rad]."""
        q = np.asarray(q, dtype=float)
        if q.shape != (14,) or not np.all(np.isfinite(q)):
            raise InputError("q", "finite (14,) joint positions [rad] in ARM_JOINT_NAMES order", repr(q.tolist()))
        parts = []
        with self._lock:
            for model, data, o_m_i, index, joints, which, ends in self._arms:
                pin.forwardKinematics(model, data, q[index])
                h = np.array([o_m_i[j].homogeneous for j in joints])[which, :3]     # (k, 3, 4)
                parts.append(ends @ h.transpose(0, 2, 1))                            # (k, 2, 3)
        parts.append(self._fixed)
        return np.concatenate(parts).transpose(2, 0, 1)

    def clearances(self, q: np.ndarray) -> np.ndarray:
        """(n_pairs,) clearance of every pair of :attr:`pairs` [m] at ``q`` (14,) [rad] (in :attr:`pairs` order)."""
        pts = self.segments(q).reshape(3, -1)[:, self._gather]      # (3, 4 n_seg + 2 n_plane)
        n = len(self._seg_r)
        p1, q1, p2, q2 = pts[:, :n], pts[:, n:2 * n], pts[:, 2 * n:3 * n], pts[:, 3 * n:4 * n]
        out = np.empty(len(self.pairs))
        out[self._order[:n]] = segment_distances(p1, q1, p2, q2) - self._seg_r
        z = pts[2, 4 * n:].reshape(2, -1)
        out[self._order[n:]] = np.minimum(z[0], z[1]) - self._plane_r - self.table_z_m
        return out

    def check(self, q: np.ndarray) -> CollisionReport:
        """The smallest clearance at ``q`` (14,) [rad] and the pair that has it.

        With coal: one Pinocchio ``computeDistances`` call (exact capsule-capsule and
        capsule-halfspace distances in C++, returning the closest pair); else
        :meth:`clearances`. The tests check that both give the same clearances.
        """
        if self._coal is not None:
            q = np.asarray(q, dtype=float)
            if q.shape != (14,) or not np.all(np.isfinite(q)):
                raise InputError("q", "finite (14,) joint positions [rad] in ARM_JOINT_NAMES order", repr(q.tolist()))
            model, data, geom, gdata, iq, q_full = self._coal
            with self._lock:
                q_full[iq] = q
                k = int(pin.computeDistances(model, data, geom, gdata, q_full))
                return CollisionReport(distance_m=float(gdata.distanceResults[k].min_distance), pair=self.pairs[k])
        d = self.clearances(q)
        k = int(np.argmin(d))
        return CollisionReport(distance_m=float(d[k]), pair=self.pairs[k])
