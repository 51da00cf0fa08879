"""One episode file logged to Rerun: what ``vitac episode view`` does.

Everything is read with the project's reader (:class:`~vitac.runtime.episode.Episode`) and
sent in bulk, one ``send_columns`` call per entity and batch of frames, on the two timelines
``frame`` and ``time`` [s] (:mod:`~vitac.runtime.viewer.entities` lists the entities):

- the cameras as the coded bytes the file stores (PNG/JPEG: no decode, no re-encode; a
  ``raw`` camera is logged as an image);
- the contact label ``/labels/contact_uv`` as a 2D point on the tactile image (the
  controller's extracted contact ``/predictions/contact_uv_px`` for an unlabelled file), and,
  with ``contact_shape``, the fitted ellipse and its major axis from re-running the contact
  extractor of paper section IV-B on each tactile frame (the file's contact settings and
  reference frame, as the labeller does; the only step that decodes images);
- completion predicted ``Î_t`` and the stop rule's ``Î`` against the label ``I_t`` (eq. 8);
- the TCP of both arms in the robot base frame: the whole path as a static line strip and
  the current position per frame; the world contact point ``/labels/contact_world``;
- manipulability ``w(q)`` per arm (eq. 1: recorded ``/predictions/manipulability``, else
  computed from ``/observations/joint_positions``) and the alert threshold ``lambda_w w_max``;
- the event log, each event at its own time (frame: the last frame at or before it).

Rows whose value is NaN (no prediction at a starved step, no contact) are left out, so a
series has one row per frame that has a value; a point entity has one row per frame, empty
on frames without contact.
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.episode import Episode
from vitac.runtime.spaces import ARMS
from vitac.runtime.viewer import entities as E
from vitac.runtime.viewer.contact_marks import ellipse_outline, major_axis

__all__ = ["EpisodeLogSummary", "log_episode", "view_episode", "default_rrd_path", "MEDIA_TYPES"]

#: Episode codec -> the media type Rerun decodes it as.
MEDIA_TYPES = {"png": "image/png", "jpeg": "image/jpeg"}
_TCP_OFFSETS = {"left": 0, "right": 7}


@dataclasses.dataclass(frozen=True)
class EpisodeLogSummary:
    """What :func:`log_episode` logged.

    Attributes:
        frames: frames of the episode. contact_frames: frames with a contact point.
        shape_frames: frames with a fitted contact ellipse (0 without ``contact_shape``).
        events: events logged. entities: the entity paths written.
        target: the ``.rrd`` file or viewer URL (set by :func:`view_episode`).
        elapsed_s: wall time of the logging [s].
    """

    frames: int
    contact_frames: int
    shape_frames: int
    events: int
    entities: tuple[str, ...]
    target: str = ""
    elapsed_s: float = 0.0


def default_rrd_path(episode_path: str | Path) -> Path:
    """The ``.rrd`` beside an episode file (``runs/cable_000.hdf5`` -> ``runs/cable_000.rrd``)."""
    p = Path(episode_path)
    name = p.name[:-len(".partial")] if p.name.endswith(".partial") else p.name
    return p.with_name(Path(name).with_suffix(".rrd").name)


class _Logger:
    """Sends one episode's columns to a stream (one instance per call of :func:`log_episode`)."""

    def __init__(self, rr: Any, stream: Any, ep: Episode):
        self.rr, self.stream, self.ep = rr, stream, ep
        self.frames = np.arange(len(ep), dtype=np.int64)
        self.times = np.asarray(ep.timestamps, float)
        self.entities: list[str] = []

    def send(self, path: str, rows: np.ndarray, columns: Any) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        if rows.size == 0:
            return
        rr = self.rr
        self.stream.send_columns(path, indexes=[rr.TimeColumn(E.FRAME_TIMELINE, sequence=self.frames[rows]),
                                                rr.TimeColumn(E.TIME_TIMELINE, duration=self.times[rows])],
                                 columns=columns)
        if path not in self.entities:
            self.entities.append(path)

    def series(self, path: str, values: np.ndarray, colour: tuple[int, int, int], name: str) -> None:
        values = np.asarray(values, float)
        rows = np.flatnonzero(np.isfinite(values))
        self.stream.log(path, self.rr.SeriesLines(colors=[colour], names=[name]), static=True)
        self.send(path, rows, self.rr.Scalars.columns(scalars=values[rows]))

    def points(self, path: str, xy: np.ndarray, colour: tuple[int, int, int], radius: float, three_d: bool) -> int:
        """One row per frame, one point on frames whose row is finite, none elsewhere."""
        has = np.all(np.isfinite(xy), axis=1)
        kind = self.rr.Points3D if three_d else self.rr.Points2D
        n = int(has.sum())
        cols = kind.columns(positions=xy[has], colors=[colour] * n, radii=[radius] * n)
        self.send(path, self.frames, cols.partition(has.astype(np.int32)))
        return n


def _contact_uv(ep: Episode) -> np.ndarray:
    if ep.labels is not None:
        return np.asarray(ep.labels.contact_uv, float)
    if "contact_uv_px" in ep.predictions:
        return np.asarray(ep.predictions["contact_uv_px"], float).reshape(len(ep), 2)
    return np.full((len(ep), 2), np.nan)


def _cameras(log: _Logger, batch_frames: int) -> None:
    rr, ep = log.rr, log.ep
    for cam in ep.cameras:
        path, codec = E.camera_path(cam), ep.image_codec(cam)
        for a in range(0, len(ep), batch_frames):
            rows = np.arange(a, min(a + batch_frames, len(ep)))
            if codec in MEDIA_TYPES:
                blobs = [ep.image_data(cam, i).tobytes() for i in rows]
                log.send(path, rows, rr.EncodedImage.columns(blob=blobs, media_type=[MEDIA_TYPES[codec]] * len(rows)))
            else:  # raw: already pixels
                for i in rows:
                    log.stream.set_time(E.FRAME_TIMELINE, sequence=int(i))
                    log.stream.set_time(E.TIME_TIMELINE, duration=float(log.times[i]))
                    log.stream.log(path, rr.Image(ep.image(cam, int(i))))
                if path not in log.entities:
                    log.entities.append(path)
    log.stream.reset_time()


def _contact_shapes(log: _Logger, extractor: Any) -> int:
    """Re-extract the contact on each tactile frame; one row per frame (empty: no contact)."""
    from vitac.runtime.config import build_config
    from vitac.runtime.contact import ContactConfig, ContactExtractor

    rr, ep = log.rr, log.ep
    if extractor is None:
        data = ep.meta.extra.get("contact")
        extractor = ContactExtractor(build_config(ContactConfig, data, ep.path) if data else None,
                                     reference=ep.tactile_reference)
    outlines, axes, counts = [], [], np.zeros(len(ep), dtype=np.int32)
    for i in range(len(ep)):
        contact = extractor.extract(ep.image("tactile", i))
        if contact is not None:
            outlines.append(ellipse_outline(contact))
            axes.append(major_axis(contact))
            counts[i] = 1
    colour = E.COLOURS["contact"]
    n = int(counts.sum())
    log.send(E.CONTACT_SHAPE, log.frames,
             rr.LineStrips2D.columns(strips=outlines, colors=[colour] * n).partition(counts))
    log.send(E.CONTACT_AXIS, log.frames, rr.LineStrips2D.columns(strips=axes, colors=[colour] * n).partition(counts))
    return n


def _manipulability(log: _Logger, kinematics: Any) -> None:
    ep = log.ep
    recorded = ep.predictions.get("manipulability")
    if kinematics is None:
        from vitac.runtime.kinematics import YumiKinematics

        kinematics = YumiKinematics()
    monitor = kinematics.manipulability_monitor()
    for k, arm in enumerate(ARMS):
        if recorded is not None and np.asarray(recorded).reshape(len(ep), -1).shape[1] == len(ARMS):
            w = np.asarray(recorded, float).reshape(len(ep), len(ARMS))[:, k]
        else:
            w = np.array([kinematics.manipulability(q, arm) for q in ep.joint_positions])
        log.series(E.manipulability_path(arm), w, E.COLOURS[arm], f"w {arm}")
        threshold = np.where(np.isfinite(w), monitor.config.lambda_w * monitor.w_max[arm], np.nan)
        log.series(E.manipulability_alert_path(arm), threshold, E.COLOURS["alert"], f"alert {arm} (0.2 w_max)")


def _world(log: _Logger) -> None:
    rr, ep = log.rr, log.ep
    log.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for arm in ARMS:
        off = _TCP_OFFSETS[arm]
        xyz = np.asarray(ep.ee_pose, float)[:, off:off + 3]
        finite = xyz[np.all(np.isfinite(xyz), axis=1)]
        if len(finite) >= 2:
            log.stream.log(E.trajectory_path(arm), rr.LineStrips3D([finite], colors=[E.COLOURS[arm]], radii=[0.002]),
                           static=True)
            log.entities.append(E.trajectory_path(arm))
        log.points(E.tcp_path(arm), xyz, E.COLOURS[arm], 0.008, three_d=True)
    if ep.labels is not None and ep.labels.contact_world is not None:
        log.points(E.WORLD_CONTACT, np.asarray(ep.labels.contact_world, float), E.COLOURS["world_contact"], 0.004,
                   three_d=True)


def _events(log: _Logger) -> int:
    ep, rr = log.ep, log.rr
    if not ep.events or len(ep) == 0:
        return 0
    t = np.array([float(e.get("time_s", 0.0) or 0.0) for e in ep.events])
    frames = np.clip(np.searchsorted(log.times, t, side="right") - 1, 0, len(ep) - 1)
    texts = []
    for e in ep.events:
        data = {k: v for k, v in e.items() if k not in ("time_s", "kind", "message")}
        texts.append(f"[{e.get('kind', '?')}] {e.get('message', '')}" + (f"  {json.dumps(data)}" if data else ""))
    levels = [E.event_level(str(e.get("kind", ""))) for e in ep.events]
    log.stream.send_columns(E.EVENTS, indexes=[rr.TimeColumn(E.FRAME_TIMELINE, sequence=frames),
                                               rr.TimeColumn(E.TIME_TIMELINE, duration=t)],
                            columns=rr.TextLog.columns(text=texts, level=levels))
    log.entities.append(E.EVENTS)
    return len(texts)


def _info(log: _Logger) -> None:
    ep = log.ep
    m = ep.meta
    outcome = json.dumps(ep.outcome) if ep.outcome is not None else "not recorded"
    doc = (f"# {ep.path.name}\n\n- object: {m.object} ({m.object_kind}, {'sim' if m.sim else 'real'})\n"
           f"- frames: {len(ep)} at {m.fps:g} Hz, {ep.duration_s:.2f} s\n- state space: {m.state_space}\n"
           f"- labelled: {'yes' if ep.labels is not None else 'no'}\n- outcome: `{outcome}`\n")
    log.stream.log(E.EPISODE, log.rr.TextDocument(doc, media_type=log.rr.MediaType.MARKDOWN), static=True)
    log.entities.append(E.EPISODE)


def log_episode(ep: Episode, stream: Any, *, contact_shape: bool = True, batch_frames: int = 64,
                extractor: Any = None, kinematics: Any = None) -> EpisodeLogSummary:
    """Log an open episode to a Rerun recording stream (module docstring: what and how).

    Args:
        ep: the open episode.
        stream: a ``rerun.RecordingStream`` (:class:`~vitac.runtime.viewer.sdk.RecordingSink`).
        contact_shape: also re-extract and draw the contact ellipse and axis (decodes every
            tactile frame).
        batch_frames: camera frames per ``send_columns`` call (bounds the memory held).
        extractor: contact extractor for ``contact_shape`` (default: the file's settings).
        kinematics: a YumiKinematics (default: built here) for ``w(q)`` and ``w_max``.

    Raises:
        ViewerUnavailable: rerun-sdk is missing.
        EpisodeCorruptError: an image fails its checksum.
    """
    from vitac.runtime.viewer.sdk import import_rerun

    rr = import_rerun()
    t0 = time.perf_counter()
    log = _Logger(rr, stream, ep)
    _info(log)
    _cameras(log, max(1, int(batch_frames)))
    contact_frames = log.points(E.CONTACT, _contact_uv(ep), E.COLOURS["contact"], 2.5, three_d=False)
    shape_frames = _contact_shapes(log, extractor) if contact_shape and len(ep) else 0
    preds = ep.predictions
    if "completion" in preds:
        log.series(E.COMPLETION_PREDICTED, preds["completion"], E.COLOURS["predicted"], "predicted Î")
    if "stop_completion" in preds:
        log.series(E.COMPLETION_STOP, preds["stop_completion"], E.COLOURS["stop"], "stop rule Î")
    if ep.labels is not None:
        log.series(E.COMPLETION_LABEL, ep.labels.completion, E.COLOURS["label"], "label I")
    if len(ep):
        _manipulability(log, kinematics)
        _world(log)
    n_events = _events(log)
    return EpisodeLogSummary(frames=len(ep), contact_frames=contact_frames, shape_frames=shape_frames,
                             events=n_events, entities=tuple(log.entities), elapsed_s=time.perf_counter() - t0)


def view_episode(path: str | Path, *, save: str | Path | None = None, connect: str | None = None,
                 contact_shape: bool = True, allow_partial: bool = False) -> EpisodeLogSummary:
    """Open an episode file and log it: to ``connect`` (a viewer URL) when given, else saved
    to ``save`` (default :func:`default_rrd_path`), written atomically.

    Raises:
        ViewerUnavailable: rerun-sdk is missing. ViewerConnectError: no viewer at ``connect``.
        EpisodeError: the file cannot be read.
    """
    from vitac.runtime.viewer.sdk import RecordingSink, import_rerun

    import_rerun()  # a missing SDK is named before the file is opened
    with Episode.open(path, allow_partial=allow_partial) as ep:
        target = None if connect is not None else (save if save is not None else default_rrd_path(path))
        with RecordingSink(save=target, connect=connect, recording_id=ep.path.stem, name=ep.path.name) as sink:
            summary = log_episode(ep, sink.stream, contact_shape=contact_shape)
        return dataclasses.replace(summary, target=sink.target)
