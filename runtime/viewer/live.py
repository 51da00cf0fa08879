"""The live viewer: a run subscriber that logs a running trace to Rerun (``vitac serve --rerun``).

:class:`LiveRerunLogger` is a :class:`~vitac.runtime.control.subscribers.RunSubscriber`: the
controller hands it every step record and event (``TracingController.subscribers``, the
watchers of every run), and it logs the same entities as the episode viewer
(:mod:`~vitac.runtime.viewer.entities`): both cameras (JPEG-coded here, quality
``jpeg_quality``, so a 30 Hz recording stays ~2 MB/s at 480 px instead of ~40 MB/s raw), the
extracted contact with its ellipse and axis, completion predicted (and the simulator's true
``s / L`` where there is one), manipulability with its alert threshold, both TCPs and their
paths, and the events.

The step thread must never wait for the viewer: :meth:`on_step` and :meth:`on_event` only put
the record on a bounded queue; one worker thread encodes and logs. Coding the two images is
most of the worker's time (about 4 ms each at 480 px, of ~12 ms a step on an idle core;
``vitac bench viewer``), so when the queue is more than half full the worker logs a step
without its images (counted in :attr:`images_skipped`: the plots stay complete, the cameras
thin out); when the queue is full, steps are dropped (counted in :attr:`dropped`; events are
never dropped). ``block=True`` (the simulated clock, tests) makes the loop wait instead and
loses nothing. TCP positions come from the logger's own kinematics model (pinocchio data is not
shared with the control thread's).

Timelines: ``frame`` counts the steps logged this session; ``time`` [s] is the run's time
plus an offset that puts each run one second after the end of the previous one, so several
runs in one daemon session follow one another on the timeline.
"""
from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from vitac.runtime.control.step_record import RunEvent, StepRecord
from vitac.runtime.control.subscribers import RunSubscriber
from vitac.runtime.spaces import ARMS
from vitac.runtime.viewer import entities as E
from vitac.runtime.viewer.contact_marks import ellipse_outline, major_axis

__all__ = ["LiveRerunLogger", "COMPLETION_TRUE", "RUN_GAP_S"]

log = logging.getLogger(__name__)

#: The simulator's true completion ``s / L`` (sim only).
COMPLETION_TRUE = "completion/sim_truth"
#: Gap between consecutive runs on the ``time`` timeline [s].
RUN_GAP_S = 1.0
_STOP = object()


class LiveRerunLogger(RunSubscriber):
    """Logs every step and event of the runs it watches to a Rerun recording.

    Args:
        sink: where the recording goes (:class:`~vitac.runtime.viewer.sdk.RecordingSink`);
            closed by :meth:`close`.
        kinematics: a YumiKinematics of the robot (default: one built here, for this logger only).
        alert_thresholds: arm -> ``lambda_w * w_max`` (paper sec. IV-B), logged beside ``w``;
            None = none logged.
        jpeg_quality: JPEG quality of the logged camera images, 1-100.
        trajectory_every: log each TCP's path so far every this many steps.
        queue_size: steps held for (or being logged by) the worker before steps are dropped.
        block: wait for the worker instead of dropping (simulated clock, tests).

    Attributes:
        logged: steps logged. dropped: steps dropped because the worker fell behind.
        images_skipped: steps logged without their camera images (the worker was behind).
        step_ms: the worker's time to encode and log each of the last 1,000 steps [ms].
    """

    def __init__(self, sink: Any, *, kinematics: Any = None, alert_thresholds: dict[str, float] | None = None,
                 jpeg_quality: int = 90, trajectory_every: int = 10, queue_size: int = 64, block: bool = False):
        from vitac.runtime.errors import InputError

        if not 1 <= int(jpeg_quality) <= 100:
            raise InputError("jpeg_quality", "an integer in [1, 100]", repr(jpeg_quality))
        if kinematics is None:
            from vitac.runtime.kinematics import YumiKinematics

            kinematics = YumiKinematics()
        self.sink, self.rr, self.stream = sink, sink.rr, sink.stream
        self.kin, self.alert_thresholds = kinematics, dict(alert_thresholds or {})
        self.jpeg_quality, self.trajectory_every = int(jpeg_quality), max(1, int(trajectory_every))
        self.block = bool(block)
        self.logged = self.dropped = self.images_skipped = 0
        self.step_ms: collections.deque[float] = collections.deque(maxlen=1000)
        self.queue_size = max(1, int(queue_size))
        #: steps and events in arrival order; at most ``queue_size`` steps (one slot each), events always
        self._queue: queue.Queue = queue.Queue()
        self._slots = threading.BoundedSemaphore(self.queue_size)
        self._frame = -1
        self._offset_s = 0.0
        self._last_time_s = 0.0
        self._last_step = -1
        self._paths: dict[str, list[np.ndarray]] = {arm: [] for arm in ARMS}
        self._closed = False
        self._static()
        self._worker = threading.Thread(target=self._work, name="rerun-live", daemon=True)
        self._worker.start()

    @classmethod
    def attach(cls, controller: Any, sink: Any, **options: Any) -> "LiveRerunLogger":
        """A logger watching every run of ``controller`` (a :class:`~vitac.runtime.control.TracingController`),
        with the alert thresholds of its manipulability monitor and ``block`` on the simulated clock.

        Args:
            controller: the controller; the logger is appended to its ``subscribers``.
            sink: the :class:`~vitac.runtime.viewer.sdk.RecordingSink`.
            options: further :class:`LiveRerunLogger` arguments.
        """
        monitor = getattr(controller, "manipulability", None)
        if monitor is not None and "alert_thresholds" not in options:
            options["alert_thresholds"] = {arm: monitor.config.lambda_w * w for arm, w in monitor.w_max.items()}
        options.setdefault("block", not controller.realtime)
        logger = cls(sink, **options)
        controller.subscribers.append(logger)
        return logger

    # -------------------------------------------------------------- subscriber side
    def on_step(self, record: StepRecord) -> None:
        """Queue the step (never blocks the step thread unless ``block``)."""
        if self._closed or not record.observation.complete:
            return
        if not (self._slots.acquire(timeout=10.0) if self.block else self._slots.acquire(blocking=False)):
            self.dropped += 1
            if self.dropped == 1:
                log.warning("rerun live logger falls behind the loop: steps are being dropped")
            return
        self._queue.put(record)

    def on_event(self, event: RunEvent) -> None:
        """Queue the event (events are rare and never dropped; this never waits)."""
        if not self._closed:
            self._queue.put(event)

    def close(self, timeout_s: float = 30.0) -> Any:
        """Log what is queued, stop the worker and close the sink; the ``.rrd`` path (None when
        streaming). Idempotent."""
        if not self._closed:
            self._closed = True
            self._queue.put(_STOP)
            self._worker.join(timeout_s)
        return self.sink.close()

    # -------------------------------------------------------------- worker side
    def _static(self) -> None:
        rr, s = self.rr, self.stream
        s.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        series = {E.COMPLETION_PREDICTED: ("predicted", "predicted Î"), E.COMPLETION_STOP: ("stop", "stop rule Î"),
                  COMPLETION_TRUE: ("label", "sim truth s/L")}
        for arm in ARMS:
            series[E.manipulability_path(arm)] = (arm, f"w {arm}")
            series[E.manipulability_alert_path(arm)] = ("alert", f"alert {arm} (0.2 w_max)")
        for path, (colour, name) in series.items():
            s.log(path, rr.SeriesLines(colors=[E.COLOURS[colour]], names=[name]), static=True)

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            try:
                if isinstance(item, RunEvent):
                    self._log_event(item)
                else:
                    t0 = time.perf_counter()
                    try:
                        self._log_step(item)
                    finally:
                        self._slots.release()
                    self.step_ms.append((time.perf_counter() - t0) * 1e3)
            except Exception:  # a viewer problem never reaches the run
                log.exception("rerun live logger: a record could not be logged")

    def _set_time(self, time_s: float) -> None:
        self.stream.set_time(E.FRAME_TIMELINE, sequence=max(self._frame, 0))
        self.stream.set_time(E.TIME_TIMELINE, duration=float(time_s))

    def _encoded(self, rgb: np.ndarray) -> Any:
        import cv2

        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            return self.rr.Image(rgb)
        return self.rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")

    def _log_step(self, record: StepRecord) -> None:
        rr, s, obs = self.rr, self.stream, record.observation
        if obs.step <= self._last_step:  # a new run whose start event was not seen
            self._new_run()
        self._last_step = obs.step
        self._frame += 1
        t = self._offset_s + float(obs.time_s)
        self._last_time_s = t
        self._set_time(t)
        if self.block or self._queue.qsize() <= self.queue_size // 2:
            for cam in ("top", "tactile"):
                s.log(E.camera_path(cam), self._encoded(obs.frames[cam].image))
        else:  # behind: keep the plots complete, thin out the images
            self.images_skipped += 1
        c = obs.contact
        colour = E.COLOURS["contact"]
        if c is None:
            s.log(E.CONTACT, rr.Points2D(np.zeros((0, 2))))
            s.log(E.CONTACT_SHAPE, rr.LineStrips2D([]))
            s.log(E.CONTACT_AXIS, rr.LineStrips2D([]))
        else:
            s.log(E.CONTACT, rr.Points2D([[c.u, c.v]], colors=[colour], radii=[2.5]))
            s.log(E.CONTACT_SHAPE, rr.LineStrips2D([ellipse_outline(c)], colors=[colour]))
            s.log(E.CONTACT_AXIS, rr.LineStrips2D([major_axis(c)], colors=[colour]))
        sa = record.action
        if sa is not None and np.isfinite(sa.completion):
            s.log(E.COMPLETION_PREDICTED, rr.Scalars([float(sa.completion)]))
            stop = sa.stop_completion if np.isfinite(sa.stop_completion) else sa.completion
            s.log(E.COMPLETION_STOP, rr.Scalars([float(stop)]))
        truth = getattr(obs.truth, "completion_true", None)
        if truth is not None and np.isfinite(truth):
            s.log(COMPLETION_TRUE, rr.Scalars([float(truth)]))
        if record.manipulability is not None:
            for arm, w in record.manipulability.w.items():
                s.log(E.manipulability_path(arm), rr.Scalars([float(w)]))
                if arm in self.alert_thresholds:
                    s.log(E.manipulability_alert_path(arm), rr.Scalars([float(self.alert_thresholds[arm])]))
        ee = self.kin.ee_pose(np.asarray(obs.robot.joint_positions, float))
        for arm, off in (("left", 0), ("right", 7)):
            xyz = np.asarray(ee[off:off + 3], float)
            s.log(E.tcp_path(arm), rr.Points3D([xyz], colors=[E.COLOURS[arm]], radii=[0.008]))
            self._paths[arm].append(xyz)
            if len(self._paths[arm]) % self.trajectory_every == 0:
                s.log(E.trajectory_path(arm), rr.LineStrips3D([np.stack(self._paths[arm])], colors=[E.COLOURS[arm]],
                                                              radii=[0.002]))
        self.logged += 1

    def _new_run(self) -> None:
        """The next run goes ``RUN_GAP_S`` after the end of the previous one, with fresh paths."""
        if self._frame >= 0:
            self._offset_s = self._last_time_s + RUN_GAP_S
        self._last_step = -1
        self._paths = {arm: [] for arm in ARMS}

    def _log_event(self, event: RunEvent) -> None:
        import json

        if event.kind == "state" and event.data.get("state") == "running":
            self._new_run()

        data = f"  {json.dumps(event.data, default=str)}" if event.data else ""
        self._set_time(self._offset_s + float(event.time_s))
        self.stream.log(E.EVENTS, self.rr.TextLog(f"[{event.kind}] {event.message}{data}",
                                                  level=E.event_level(event.kind)))
