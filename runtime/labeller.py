"""The labeller: completion and centre-weight labels of an episode (paper section IV-C, "Global Task Loss").

It turns each frame's tactile image into the label arrays stored under ``/labels`` of the
episode file (their format, :class:`~vitac.runtime.episode.schema.Labels`, lives with the rest
of the file's in :mod:`vitac.runtime.episode.schema`):

1. contact pixel ``p_t^tac = (u, v)`` [px] from the tactile image
   (:class:`vitac.runtime.contact.ContactExtractor`; "no contact" is a first-class result);
2. pad (gripper) frame, paper eq. 6: ``p_t^gripper = ((u - u_c) / p2m, (v - v_c) / p2m, 0)``
   (:meth:`vitac.runtime.tactile.TactilePad.pixel_to_pad`);
3. world, paper eq. 7: ``p_t = T^world_gripper p_t^gripper`` with
   ``T^world_gripper = transform_tcp_to_world @ transform_pad_to_tcp`` of the *sliding*
   (right) gripper, its TCP pose read from ``/observations/ee_pose``;
4. completion index, paper eq. 8: ``I_t = min(max(||p_t - p_0|| / ||p_T - p_0||, 0), 1)``;
5. centre weight, paper eq. 4: ``w_t = exp(-||p_t^tac - c|| / ||c||)``.

Equation numbers count the paper's ``equation`` environments in order (eq. 1 is
manipulability, eq. 4 the centre weight, eq. 6 the pad-frame point, eq. 7 the world point,
eq. 8 the completion index, eq. 9 the task loss).

Choices the paper leaves open (documented here, used everywhere):

- ``p_0``, the fixed point, is the holding (left) gripper's TCP position at frame 0: the
  object is pinched there for the whole demonstration. The sliding arm (with the tactile
  sensor) is the right one unless ``meta.extra["sliding_arm"]`` says ``"left"``.
- ``p_T`` is the world contact point of the *last frame with contact* (the end of the
  traced length, a demonstration ends at the object's end).
- No-contact rule: frames before the first contact get ``I = 0``; a frame without contact
  after one with contact holds the last valid completion (``I`` is carried forward);
  ``contact_uv`` stays NaN on every frame without contact, and its centre weight is the
  floor ``exp(-1)`` (:func:`vitac.runtime.contact.centre_weight`).
- An episode with no contact on any frame raises :class:`LabelError`: it is not usable as
  training data and a silently all-zero label would teach the policy to never finish.
"""
from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from vitac.runtime.config import build_config
from vitac.runtime.contact import ContactConfig, ContactExtractor, centre_weight
from vitac.runtime.episode.schema import Labels
from vitac.runtime.errors import EpisodeError, InputError, describe_array
from vitac.runtime.tactile import TactilePad
from vitac.runtime.transforms import pose_to_matrix

if TYPE_CHECKING:  # pragma: no cover - typing only
    from vitac.runtime.episode.reader import Episode

__all__ = ["LabelError", "completion_index", "hold_no_contact", "contact_to_world",
           "label_episode", "episode_pad", "episode_arms", "episode_transform_pad_to_tcp", "SLIDING_ARM",
           "HOLDING_ARM"]

log = logging.getLogger(__name__)

#: The arm that slides along the object and carries the tactile sensor (default).
SLIDING_ARM = "right"
#: The arm that holds the fixed end ``p_0`` (default).
HOLDING_ARM = "left"
_ARMS = ("left", "right")
#: Smallest traced length ``||p_T - p_0||`` in [m] that can normalise a completion index.
MIN_TRACED_LENGTH_M = 1e-3


class LabelError(EpisodeError):
    """An episode cannot be labelled (no contact on any frame, degenerate geometry)."""


def completion_index(contact_world: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """Completion index ``I_t = clip(||p_t - p_0|| / ||p_T - p_0||, 0, 1)`` (paper eq. 8).

    Args:
        contact_world: ``(T, 3)`` contact points ``p_t`` in the world frame [m]; NaN rows are
            frames without contact and give NaN (see :func:`hold_no_contact`).
        p0: ``(3,)`` the fixed point ``p_0`` in the world frame [m].

    Returns:
        ``(T,)`` completion in [0, 1] (NaN where ``contact_world`` is NaN). ``p_T`` is the
        last row with a contact.

    Raises:
        InputError: bad shapes, no row with contact, or ``||p_T - p_0||`` below 1 mm.
    """
    p = np.asarray(contact_world, dtype=float)
    p0 = np.asarray(p0, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError("contact_world", "(T, 3) points [m]", describe_array(p))
    if p0.shape != (3,) or not np.all(np.isfinite(p0)):
        raise InputError("p0", "finite (3,) point [m]", describe_array(p0))
    valid = np.all(np.isfinite(p), axis=1)
    if not np.any(valid):
        raise InputError("contact_world", "at least one frame with contact", "no finite row")
    p_final = p[np.flatnonzero(valid)[-1]]
    length = float(np.linalg.norm(p_final - p0))
    if length < MIN_TRACED_LENGTH_M:
        raise InputError("contact_world", f"a final contact at least {MIN_TRACED_LENGTH_M} m from p0",
                         f"||p_T - p_0|| = {length:.2e} m")
    out = np.full(p.shape[0], np.nan)
    out[valid] = np.clip(np.linalg.norm(p[valid] - p0, axis=1) / length, 0.0, 1.0)
    return out


def hold_no_contact(completion: np.ndarray) -> np.ndarray:
    """Apply the no-contact rule to a completion series with NaN where there was no contact.

    Frames before the first contact get 0; a NaN after a valid value holds that value.
    ``completion (T,)`` -> ``(T,)`` finite.
    """
    c = np.asarray(completion, dtype=float).copy()
    last = 0.0
    for i, x in enumerate(c):
        if np.isfinite(x):
            last = float(x)
        else:
            c[i] = last
    return c


def contact_to_world(contact_uv: np.ndarray, ee_pose: np.ndarray, pad: TactilePad,
                     transform_pad_to_tcp: np.ndarray, sliding_arm: str = SLIDING_ARM) -> np.ndarray:
    """Contact pixels -> world points through the sliding gripper (paper eqs. 6-7).

    Args:
        contact_uv: ``(T, 2)`` contact pixels [px], NaN = no contact.
        ee_pose: ``(T, 14)`` both TCP poses ``x y z qw qx qy qz`` per arm in the base frame [m].
        pad: the tactile pad geometry at the tactile image's resolution.
        transform_pad_to_tcp: ``(4, 4)`` pose of the pad frame in the sliding TCP frame.
        sliding_arm: ``"left"`` or ``"right"``, the arm carrying the tactile sensor.

    Returns:
        ``(T, 3)`` contact points in the robot base frame [m]; NaN rows = no contact.
    """
    uv = np.asarray(contact_uv, dtype=float)
    ee = np.asarray(ee_pose, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError("contact_uv", "(T, 2) [px]", describe_array(uv))
    if ee.shape != (uv.shape[0], 14):
        raise InputError("ee_pose", f"({uv.shape[0]}, 14)", describe_array(ee))
    p_pad = pad.pixel_to_pad(uv)                                                 # (T, 3)
    p_pad_h = np.concatenate([p_pad, np.ones((uv.shape[0], 1))], axis=1)        # (T, 4)
    off = 7 * _ARMS.index(sliding_arm)
    out = np.full((uv.shape[0], 3), np.nan)
    for t in np.flatnonzero(np.all(np.isfinite(uv), axis=1)):
        transform_pad_to_world = pose_to_matrix(ee[t, off:off + 7]) @ transform_pad_to_tcp
        out[t] = (transform_pad_to_world @ p_pad_h[t])[:3]
    return out


def episode_pad(episode: "Episode") -> TactilePad:
    """The tactile pad of an episode at its tactile image's resolution.

    ``meta.extra["tactile_pad"]`` (a :class:`TactilePad` dict, stored by the simulator) when
    present, else the :class:`TactilePad` defaults; either is resized to the stored tactile
    image size (the metric extent is kept).
    """
    height, width = episode.image_size("tactile")
    data = episode.meta.extra.get("tactile_pad")
    pad = build_config(TactilePad, data, episode.path) if data else TactilePad()
    if (pad.image_width_px, pad.image_height_px) != (width, height):
        pad = pad.resized(width, height)
    return pad


def _as_transform(value: Any, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape == (7,):
        return pose_to_matrix(a)
    if a.shape == (4, 4) and np.all(np.isfinite(a)):
        return a
    raise InputError(name, "a pose 7-vector (x y z qw qx qy qz) or a (4, 4) transform", describe_array(a))


def episode_arms(episode: "Episode") -> tuple[str, str]:
    """``(sliding_arm, holding_arm)`` of an episode: ``meta.extra["sliding_arm"]``, default right.

    Raises:
        LabelError: ``sliding_arm`` is not ``"left"`` or ``"right"``.
    """
    sliding = episode.meta.extra.get("sliding_arm", SLIDING_ARM)
    if sliding not in _ARMS:
        raise LabelError(episode.path, f"meta extra 'sliding_arm' must be 'left' or 'right', got {sliding!r}")
    return sliding, _ARMS[1 - _ARMS.index(sliding)]


def episode_transform_pad_to_tcp(episode: "Episode") -> np.ndarray:
    """``(4, 4)`` pad-in-TCP transform of the sliding gripper for an episode.

    ``meta.extra["transform_pad_to_tcp"]`` (7-vector, 4x4, or arm -> either) when present,
    else the kinematics default ``KinematicsConfig().transform_pad_to_tcp[sliding_arm]``.
    """
    sliding, _ = episode_arms(episode)
    value = episode.meta.extra.get("transform_pad_to_tcp")
    if isinstance(value, dict):
        value = value.get(sliding)
    if value is not None:
        return _as_transform(value, "meta.extra.transform_pad_to_tcp")
    from vitac.runtime.kinematics.config import KinematicsConfig

    return _as_transform(KinematicsConfig().transform_pad_to_tcp[sliding], "transform_pad_to_tcp")


def label_episode(episode: "Episode", extractor: ContactExtractor | None = None,
                  pad: TactilePad | None = None, transform_pad_to_tcp: Any = None,
                  fixed_point: np.ndarray | None = None) -> Labels:
    """Compute the labels of one episode (module docstring: pipeline, eqs. 4 and 6-8, rules).

    Args:
        episode: an open :class:`~vitac.runtime.episode.reader.Episode`.
        extractor: contact extractor; default a ``ContactExtractor`` with the episode's
            ``meta.extra["contact"]`` :class:`ContactConfig` when present (else the defaults)
            and the file's tactile reference frame when it has one.
        pad: tactile pad geometry; default :func:`episode_pad`.
        transform_pad_to_tcp: pad pose in the sliding TCP frame (7-vector or 4x4); default
            :func:`episode_transform_pad_to_tcp`.
        fixed_point: ``p_0`` in the world frame [m]; default the holding (left) TCP position
            at frame 0.

    Returns:
        :class:`Labels` with ``contact_world`` and ``info`` (fixed and final points, traced
        length, contact fraction, pad, transform, extractor settings).

    Raises:
        LabelError: the episode is empty or has no contact on any frame, or its traced length
            ``||p_T - p_0||`` is below 1 mm.
    """
    n = len(episode)
    if n == 0:
        raise LabelError(episode.path, "cannot label an episode with no frames")
    if extractor is None:
        data = episode.meta.extra.get("contact")
        extractor = ContactExtractor(build_config(ContactConfig, data, episode.path) if data else None,
                                     reference=episode.tactile_reference)
    pad = pad if pad is not None else episode_pad(episode)
    height, width = episode.image_size("tactile")
    if (pad.image_width_px, pad.image_height_px) != (width, height):
        raise InputError("pad", f"a TactilePad of the tactile image size {width}x{height} px (use pad.resized)",
                         f"{pad.image_width_px}x{pad.image_height_px} px")
    sliding, holding = episode_arms(episode)
    t_pad = (_as_transform(transform_pad_to_tcp, "transform_pad_to_tcp") if transform_pad_to_tcp is not None
             else episode_transform_pad_to_tcp(episode))
    ee = episode.ee_pose
    off = 7 * _ARMS.index(holding)
    p0 = np.asarray(fixed_point, dtype=float) if fixed_point is not None else ee[0, off:off + 3].copy()

    uv = np.full((n, 2), np.nan)
    for t in range(n):
        contact = extractor.extract(episode.image("tactile", t))
        if contact is not None:
            uv[t] = (contact.u, contact.v)
    has = np.all(np.isfinite(uv), axis=1)
    if not np.any(has):
        raise LabelError(episode.path, f"no contact found on any of its {n} tactile frames "
                         "(wrong contact threshold/polarity, or the sensor saw nothing)")
    world = contact_to_world(uv, ee, pad, t_pad, sliding)
    try:
        raw = completion_index(world, p0)
    except InputError as exc:
        raise LabelError(episode.path, str(exc)) from None
    completion = hold_no_contact(raw)
    weight = centre_weight(uv, pad.centre_px)
    last = int(np.flatnonzero(has)[-1])
    if has.mean() < 0.5:
        log.warning("%s: contact on only %.0f %% of frames", episode.path, 100 * has.mean())
    info = {
        "rule": "before first contact 0; no-contact frames hold the last completion; p0 = holding TCP at frame 0; "
                "pT = last contact",
        "fixed_point_m": p0.tolist(), "final_point_m": world[last].tolist(), "final_frame": last,
        "traced_length_m": float(np.linalg.norm(world[last] - p0)), "contact_fraction": float(has.mean()),
        "first_contact_frame": int(np.flatnonzero(has)[0]),
        "sliding_arm": sliding, "holding_arm": holding, "pad": pad.model_dump(),
        "transform_pad_to_tcp": t_pad.tolist(),
        "extractor": _extractor_config(extractor),
    }
    return Labels(contact_uv=uv, completion=completion, centre_weight=np.asarray(weight, dtype=float),
                  contact_world=world, info=info)


def _extractor_config(extractor: Any) -> Any:
    config = getattr(extractor, "config", None)
    dump = getattr(config, "model_dump", None)
    return dump(mode="json") if callable(dump) else type(extractor).__name__
