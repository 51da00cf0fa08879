"""What a vitac Rerun recording holds: its timelines, entity paths, colours and default layout.

One layout for both producers, the episode viewer (:mod:`~vitac.runtime.viewer.episode_log`)
and the daemon's live logger (:mod:`~vitac.runtime.viewer.live`), so a saved episode and a
live trace look the same in the viewer. Names follow the paper's words:

================================  =========================  ====================================
entity path                       archetype                  from (episode file / live step)
================================  =========================  ====================================
``cameras/top``                   EncodedImage (Image: raw)  ``/observations/images/top``
``cameras/tactile``               EncodedImage (Image: raw)  ``/observations/images/tactile``
``cameras/tactile/contact``       Points2D (0 or 1 point)    ``/labels/contact_uv`` (live: the
                                                             extracted contact) [px]
``cameras/tactile/contact_shape`` LineStrips2D               the fitted contact ellipse, paper
                                                             sec. IV-B (:mod:`.contact_marks`)
``cameras/tactile/contact_axis``  LineStrips2D               the ellipse's major axis (the
                                                             object's direction on the gel)
``completion/predicted``          Scalars                    ``/predictions/completion`` ``Î_t``
``completion/stop``               Scalars                    ``/predictions/stop_completion``
``completion/label``              Scalars                    ``/labels/completion`` ``I_t`` (eq. 8)
``manipulability/<arm>``          Scalars                    ``/predictions/manipulability``, else
                                                             ``w(q)`` from the joints (eq. 1)
``manipulability/<arm>_alert``    Scalars                    ``lambda_w * w_max`` (sec. IV-B)
``world/tcp/<arm>``               Points3D (1 point)         ``/observations/ee_pose`` [m]
``world/tcp/<arm>/trajectory``    LineStrips3D               the TCP path [m] (episode: whole,
                                                             static; live: so far)
``world/contact``                 Points3D                   ``/labels/contact_world`` [m]
``events``                        TextLog                    ``/events``
``episode``                       TextDocument (static)      file, object, length, outcome
================================  =========================  ====================================

Timelines: ``frame`` (sequence: the frame index of the episode; live, the count of steps
logged this session) and ``time`` (duration [s]: ``/observations/timestamps``; live, run time
offset so that consecutive runs follow one another). The ``<arm>`` names are ``left`` and
``right`` (:data:`vitac.runtime.spaces.ARMS`), the robot base frame is the 3D world frame.
"""
from __future__ import annotations

from typing import Any

__all__ = ["FRAME_TIMELINE", "TIME_TIMELINE", "TOP", "TACTILE", "CONTACT", "CONTACT_SHAPE", "CONTACT_AXIS",
           "COMPLETION_PREDICTED", "COMPLETION_STOP", "COMPLETION_LABEL", "WORLD_CONTACT", "EVENTS", "EPISODE",
           "manipulability_path", "manipulability_alert_path", "tcp_path", "trajectory_path", "camera_path",
           "COLOURS", "EVENT_LEVELS", "event_level", "default_blueprint", "APPLICATION_ID"]

#: The Rerun application id of every vitac recording.
APPLICATION_ID = "vitac-tracing"
FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"

TOP = "cameras/top"
TACTILE = "cameras/tactile"
CONTACT = "cameras/tactile/contact"
CONTACT_SHAPE = "cameras/tactile/contact_shape"
CONTACT_AXIS = "cameras/tactile/contact_axis"
COMPLETION_PREDICTED = "completion/predicted"
COMPLETION_STOP = "completion/stop"
COMPLETION_LABEL = "completion/label"
WORLD_CONTACT = "world/contact"
EVENTS = "events"
EPISODE = "episode"

#: RGB colours [0-255] of the logged series and markers.
COLOURS: dict[str, tuple[int, int, int]] = {
    "contact": (40, 230, 60), "predicted": (255, 150, 30), "stop": (200, 90, 220), "label": (60, 160, 255),
    "left": (70, 140, 255), "right": (255, 90, 70), "alert": (150, 150, 150), "world_contact": (40, 230, 60),
}

#: Event kind (``RunEvent.kind``) -> Rerun text-log level.
EVENT_LEVELS = {"fault": "ERROR", "warning": "WARN", "state": "INFO", "chunk": "DEBUG", "completion": "INFO",
                "info": "INFO", "episode": "INFO", "recovered": "WARN"}


def camera_path(camera: str) -> str:
    """Entity path of one camera's images (``top`` -> ``cameras/top``)."""
    return f"cameras/{camera}"


def manipulability_path(arm: str) -> str:
    """Entity path of one arm's Yoshikawa index ``w(q)`` (paper eq. 1)."""
    return f"manipulability/{arm}"


def manipulability_alert_path(arm: str) -> str:
    """Entity path of one arm's alert threshold ``lambda_w * w_max`` (paper sec. IV-B)."""
    return f"manipulability/{arm}_alert"


def tcp_path(arm: str) -> str:
    """Entity path of one arm's TCP position, a 3D point in the robot base frame [m]."""
    return f"world/tcp/{arm}"


def trajectory_path(arm: str) -> str:
    """Entity path of one arm's TCP path, a 3D line strip in the robot base frame [m]."""
    return f"world/tcp/{arm}/trajectory"


def event_level(kind: str) -> str:
    """The Rerun text-log level of an event kind (``INFO`` for kinds not listed)."""
    return EVENT_LEVELS.get(kind, "INFO")


def default_blueprint() -> Any:
    """The viewer layout: both cameras (contact drawn on the tactile one), the completion and
    manipulability plots, the TCP paths in 3D and the event log (needs rerun-sdk imported:
    :func:`~vitac.runtime.viewer.sdk.import_rerun` first)."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial2DView(name="top camera", origin=TOP),
                         rrb.Spatial2DView(name="tactile (contact)", origin=TACTILE)),
            rrb.Vertical(rrb.TimeSeriesView(name="completion: predicted vs label", origin="completion"),
                         rrb.TimeSeriesView(name="manipulability w(q)", origin="manipulability"),
                         rrb.Spatial3DView(name="TCP trajectories", origin="world"),
                         rrb.TextLogView(name="events", origin=EVENTS)),
            column_shares=[1, 1]),
        collapse_panels=False)
