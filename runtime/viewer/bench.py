"""``vitac bench viewer``: what logging to Rerun costs, for an episode file and for a live trace.

One simulated trace (the scripted expert through the controller, simulated clock, 480 px
cameras; 128 px with ``--quick``) is run with the live logger attached (``block=True``: every
step logged), then labelled and viewed with :func:`~vitac.runtime.viewer.episode_log.view_episode`:

- ``live_worker_step_ms``: the live logger's worker time per step (JPEG-code both images,
  contact marks, forward kinematics, log), per step; the control loop only queues the record;
- ``view_per_frame_ms``: ``vitac episode view`` (contact ellipse re-extracted) per frame;
- ``view_per_frame_ms_no_shape``: with ``--no-contact-shape`` (no image decoded) per frame;
- ``rrd_bytes_per_frame`` / ``episode_bytes_per_frame``: the saved recording against the episode file.

Needs the ``viewer`` extra. Figures only; tests never assert on them.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise

__all__ = ["run"]


def run(options: BenchOptions) -> BenchReport:
    """The ``vitac bench viewer`` entry point (module docstring)."""
    from vitac.runtime.control import TraceParams, build_sim_controller
    from vitac.runtime.episode import Episode, write_labels
    from vitac.runtime.labeller import label_episode
    from vitac.runtime.viewer.episode_log import view_episode
    from vitac.runtime.viewer.live import LiveRerunLogger
    from vitac.runtime.viewer.sdk import RecordingSink

    size = 128 if options.quick else 480
    repeats = options.n(3, 1)
    with tempfile.TemporaryDirectory(prefix="vitac-bench-viewer-") as tmp:
        d = Path(tmp)
        controller = build_sim_controller("cable", policy="expert", episodes_dir=d, realtime=False, image_size=size)
        logger = LiveRerunLogger.attach(controller, RecordingSink(save=d / "live.rrd"))
        try:
            summary = controller.run_episode(TraceParams(max_duration_s=2.0), timeout=600)
        finally:
            controller.close()
            logger.close()
        live_ms = list(logger.step_ms)
        with Episode.open(summary.path) as ep:
            frames = len(ep)
            codecs = {cam: ep.image_codec(cam) for cam in ep.cameras}
            labels = label_episode(ep)
        write_labels(summary.path, labels)
        timings: dict[bool, list[float]] = {True: [], False: []}
        for _ in range(repeats):
            for shape in (True, False):
                t0 = time.perf_counter()
                view_episode(summary.path, save=d / f"view_{shape}.rrd", contact_shape=shape)
                timings[shape].append((time.perf_counter() - t0) * 1e3 / frames)
        rrd_bytes = (d / "view_True.rrd").stat().st_size
        episode_bytes = summary.path.stat().st_size
    report = BenchReport("viewer", config={"image_size_px": size, "frames": frames, "repeats": repeats,
                                           "codecs": codecs, "live_steps_logged": logger.logged})
    report.results.append(summarise("live_worker_step_ms", live_ms, "ms"))
    report.results.append(summarise("view_per_frame_ms", timings[True], "ms"))
    report.results.append(summarise("view_per_frame_ms_no_shape", timings[False], "ms"))
    report.results.append(figure("rrd_bytes_per_frame", rrd_bytes / frames, "B"))
    report.baselines.append(figure("episode_bytes_per_frame", episode_bytes / frames, "B",
                                   source="the episode file itself"))
    report.results.append(figure("live_worker_step_ms_mean", float(np.mean(live_ms)) if live_ms else float("nan"),
                                 "ms"))
    return report
