"""The Rerun viewer: `vitac episode view` and the live logger, read back with Rerun's own reader."""
from __future__ import annotations

import dataclasses
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from vitac.cli import main
from vitac.runtime.control import TraceParams, build_sim_controller
from vitac.runtime.control.subscribers import RunSubscriber
from vitac.runtime.episode import Episode, EpisodeMeta, EpisodeWriter, write_labels
from vitac.runtime.labeller import label_episode
from vitac.runtime.viewer import entities as E
from vitac.runtime.viewer.episode_log import default_rrd_path, view_episode
from vitac.runtime.viewer.live import COMPLETION_TRUE, LiveRerunLogger
from vitac.runtime.viewer.rrd_contents import read_rrd
from vitac.runtime.viewer.sdk import RecordingSink, ViewerConnectError, check_viewer_listening

pytest.importorskip("rerun")


def _controller(tmp_path):
    return build_sim_controller("cable", policy="expert", episodes_dir=tmp_path, realtime=False, image_size=64,
                                tactile_size=96)


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    """A labelled 1.5 s sim trace recorded by the controller (expert policy, 64/96 px)."""
    d = tmp_path_factory.mktemp("viewer")
    controller = _controller(d)
    try:
        summary = controller.run_episode(TraceParams(max_duration_s=1.5), timeout=120)
    finally:
        controller.close()
    with Episode.open(summary.path) as ep:
        labels = label_episode(ep)
    uv = labels.contact_uv.copy()
    uv[[3, 7]] = np.nan  # two frames without a contact label: their point rows must be empty
    write_labels(summary.path, dataclasses.replace(labels, contact_uv=uv))
    return summary.path


@pytest.fixture(scope="module")
def recording(episode):
    """``vitac episode view FILE`` (the default .rrd beside it), read back."""
    assert main(["episode", "view", str(episode)]) == 0
    out = default_rrd_path(episode)
    assert out.is_file() and out.name == episode.with_suffix(".rrd").name
    return read_rrd(out)


def _scalars(rows) -> np.ndarray:
    return np.array([v[0] for v in rows.column("Scalars:scalars")], float)


def test_every_entity_is_there_with_one_row_per_frame(episode, recording):
    """Both cameras, contact, completion, TCPs, manipulability, events; frame and time timelines match."""
    with Episode.open(episode) as ep:
        n, ts = len(ep), ep.timestamps
        top_bytes = [ep.image_data("top", i).tobytes() for i in (0, n - 1)]
    assert n >= 30
    expected = [E.TOP, E.TACTILE, E.CONTACT, E.CONTACT_SHAPE, E.CONTACT_AXIS, E.COMPLETION_PREDICTED,
                E.COMPLETION_STOP, E.COMPLETION_LABEL, E.tcp_path("left"), E.tcp_path("right"),
                E.trajectory_path("left"), E.WORLD_CONTACT, E.manipulability_path("left"),
                E.manipulability_alert_path("right"), E.EVENTS, E.EPISODE]
    missing = [p for p in expected if p not in recording]
    assert not missing, sorted(recording)
    for path in (E.TOP, E.TACTILE, E.CONTACT, E.COMPLETION_LABEL, E.tcp_path("right")):
        rows = recording[path]
        assert len(rows) == n, path
        np.testing.assert_array_equal(rows.timelines[E.FRAME_TIMELINE], np.arange(n))
        np.testing.assert_allclose(rows.times_s(E.TIME_TIMELINE), ts, atol=1e-9)
    top = recording[E.TOP]
    assert {m[0] for m in top.column("EncodedImage:media_type")} == {"image/jpeg"}
    blobs = top.column("EncodedImage:blob")
    assert [bytes(blobs[0][0]), bytes(blobs[-1][0])] == top_bytes  # the stored JPEG bytes, not re-encoded


def test_completion_predicted_and_label_match_the_file(episode, recording):
    """The completion series are the file's /predictions and /labels values, on their frames."""
    with Episode.open(episode) as ep:
        pred, stop, label = ep.predictions["completion"], ep.predictions["stop_completion"], ep.labels.completion
    for path, values in ((E.COMPLETION_PREDICTED, pred), (E.COMPLETION_STOP, stop), (E.COMPLETION_LABEL, label)):
        rows = recording[path]
        frames = np.flatnonzero(np.isfinite(values))
        np.testing.assert_array_equal(rows.timelines[E.FRAME_TIMELINE], frames)
        np.testing.assert_allclose(_scalars(rows), values[frames], rtol=0, atol=1e-12)
    assert np.ptp(label) > 0.0  # a trace that moved: a constant series would prove little


def test_contact_points_match_the_labels_and_the_ellipse_is_centred_on_them(episode, recording):
    """One point per labelled frame at /labels/contact_uv, none where the label is NaN; the ellipse
    re-extracted from the tactile frame is centred on the contact."""
    with Episode.open(episode) as ep:
        uv = ep.labels.contact_uv
    points = recording[E.CONTACT].column("Points2D:positions")
    shapes = recording[E.CONTACT_SHAPE].column("LineStrips2D:strips")
    for t, (p, strips) in enumerate(zip(points, shapes)):
        if t in (3, 7):
            assert p in (None, []), (t, p)
            continue
        np.testing.assert_allclose(np.asarray(p[0]), uv[t], atol=1e-3)  # float32 in Rerun
        outline = np.asarray(strips[0])[:-1]  # closed polyline: last point repeats the first
        np.testing.assert_allclose(outline.mean(axis=0), uv[t], atol=0.01)


def test_tcp_paths_and_manipulability_follow_the_file(episode, recording):
    """TCP points are /observations/ee_pose positions, the static path holds every frame; w(q) is
    the recorded /predictions/manipulability with its 0.2 w_max threshold beside it."""
    with Episode.open(episode) as ep:
        ee, w = ep.ee_pose, ep.predictions["manipulability"]
    right = np.array([p[0] for p in recording[E.tcp_path("right")].column("Points3D:positions")])
    np.testing.assert_allclose(right, ee[:, 7:10], atol=1e-6)
    path = np.asarray(recording[E.trajectory_path("left")].static["LineStrips3D:strips"][0])
    np.testing.assert_allclose(path, ee[:, 0:3], atol=1e-6)
    frames = np.flatnonzero(np.isfinite(w[:, 0]))
    np.testing.assert_allclose(_scalars(recording[E.manipulability_path("left")]), w[frames, 0], atol=1e-12)
    alert = _scalars(recording[E.manipulability_alert_path("left")])
    assert np.all(alert > 0) and np.all(alert < w[frames, 0])  # a sim trace far from singular


def test_events_are_logged_at_their_times(episode, recording):
    """Every /events entry is one text-log row at its time, faults as errors."""
    with Episode.open(episode) as ep:
        events = ep.events
    rows = recording[E.EVENTS]
    assert len(rows) == len(events) > 0
    np.testing.assert_allclose(np.sort(rows.times_s()), np.sort([e["time_s"] for e in events]), atol=1e-9)
    texts = [t[0] for t in rows.column("TextLog:text")]
    assert any(t.startswith("[state] running") for t in texts)


def test_a_raw_camera_and_an_unlabelled_file_are_viewed(tmp_path):
    """A raw-coded top camera is logged as images; without labels no label series is written."""
    path = tmp_path / "raw.hdf5"
    meta = EpisodeMeta(sim=True, object="cable", object_kind="1d")
    with EpisodeWriter(path, meta, top="raw") as w:
        for t in range(5):
            ee = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, -0.02 * t, 0.2, 1, 0, 0, 0])
            g = np.zeros(2)
            w.append(top=np.full((16, 24, 3), 10 * t, np.uint8), tactile=np.full((96, 96, 3), 90, np.uint8),
                     ee_pose=ee, joint_positions=np.zeros(14), gripper=g, qpos=np.concatenate([ee, g]),
                     action=np.concatenate([ee, g]))
    summary = view_episode(path, save=tmp_path / "out.rrd", contact_shape=False)
    assert summary.frames == 5 and summary.contact_frames == 0 and summary.shape_frames == 0
    rec = read_rrd(tmp_path / "out.rrd")
    assert len(rec[E.TOP]) == 5 and "Image:buffer" in rec[E.TOP].components
    assert E.COMPLETION_LABEL not in rec and E.CONTACT_SHAPE not in rec
    assert len(rec[E.manipulability_path("right")]) == 5  # computed from the joints


def test_connect_without_a_viewer_is_a_clear_error(episode, tmp_path):
    """--connect to a port where nothing listens names the URL; nothing is written."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    before = sorted(episode.parent.iterdir())
    with pytest.raises(ViewerConnectError, match=re.escape(f"no Rerun viewer at {url}")):
        view_episode(episode, connect=url)
    assert sorted(episode.parent.iterdir()) == before


def test_the_rrd_is_written_atomically(tmp_path):
    """A failure while logging leaves neither the .rrd nor its temporary file."""
    out = tmp_path / "x.rrd"
    with pytest.raises(RuntimeError):
        with RecordingSink(save=out) as sink:
            sink.stream.log("a", sink.rr.Scalars([1.0]))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_missing_rerun_names_the_viewer_extra(torch_free, episode):
    """Without rerun-sdk every viewer module imports and the command names the `viewer` extra."""
    code = f"""
    class _NoRerun(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "rerun" or name.startswith("rerun."):
                raise ImportError("No module named 'rerun'")
    sys.meta_path.insert(0, _NoRerun())
    import vitac.runtime.viewer.live, vitac.runtime.viewer.episode_log, vitac.runtime.viewer.rrd_contents
    from vitac.cli import main
    sys.exit(main(["episode", "view", {str(episode)!r}, "--save", "/nonexistent/x.rrd"]))
    """
    r = torch_free(code, timeout=120)
    assert r.returncode == 1, r.stderr
    assert "pip install vitac-tracing[viewer]" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_live_logger_records_every_step_of_consecutive_runs(tmp_path):
    """Two sim runs through the live logger: one row per recorded frame, the run's predicted
    completion and the simulator's truth, the second run after the first on the time timeline."""
    controller = _controller(tmp_path)
    sink = RecordingSink(save=tmp_path / "live.rrd")
    logger = LiveRerunLogger.attach(controller, sink)
    try:
        runs = [controller.run_episode(TraceParams(max_duration_s=0.5), timeout=60) for _ in range(2)]
    finally:
        controller.close()
    assert logger.close() == tmp_path / "live.rrd" and logger.dropped == 0
    rec = read_rrd(tmp_path / "live.rrd")
    eps = [Episode.open(r.path) for r in runs]
    try:
        n = [len(e) for e in eps]
        for path in (E.TOP, E.TACTILE, E.CONTACT, E.tcp_path("left"), COMPLETION_TRUE):
            assert len(rec[path]) == sum(n), path
        pred = np.concatenate([e.predictions["completion"] for e in eps])
        np.testing.assert_allclose(_scalars(rec[E.COMPLETION_PREDICTED]), pred[np.isfinite(pred)], atol=1e-12)
        truth = np.concatenate([e.sim["completion_true"] for e in eps])
        np.testing.assert_allclose(_scalars(rec[COMPLETION_TRUE]), truth, atol=1e-12)
        t = rec[E.TOP].times_s()
        np.testing.assert_allclose(t[:n[0]], eps[0].timestamps, atol=1e-9)
        assert t[n[0]] >= t[n[0] - 1] + 1.0  # the second run starts a gap after the first ends
        uv = np.concatenate([e.predictions["contact_uv_px"] for e in eps])
        pts = rec[E.CONTACT].column("Points2D:positions")
        np.testing.assert_allclose(np.array([p[0] for p in pts]), uv, atol=1e-3)
        assert len(rec[E.EVENTS]) == sum(len(e.events) for e in eps)
    finally:
        for e in eps:
            e.close()


def test_connect_streams_to_a_running_viewer(episode, tmp_path):
    """--connect URL: a Rerun server (`rerun --save`, the viewer's receiving side, headless)
    receives every frame of the episode."""
    rerun_bin = Path(sys.executable).with_name("rerun")
    if not rerun_bin.is_file():
        pytest.skip("the rerun command is not installed beside this interpreter")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    received, url = tmp_path / "received.rrd", f"rerun+http://127.0.0.1:{port}/proxy"
    proc = subprocess.Popen([str(rerun_bin), "--port", str(port), "--save", str(received)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                check_viewer_listening(url)
                break
            except ViewerConnectError:
                assert proc.poll() is None and time.monotonic() < deadline, "rerun server did not start"
                time.sleep(0.1)
        assert main(["episode", "view", str(episode), "--connect", url, "--no-contact-shape"]) == 0
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    with Episode.open(episode) as ep:
        n = len(ep)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a stream saved by the server has no footer: read by scanning
        rec = read_rrd(received)
    assert len(rec[E.TOP]) == len(rec[E.COMPLETION_LABEL]) == n


def test_a_corrupt_image_is_named_and_leaves_no_recording(episode, tmp_path, capsys):
    """A flipped byte in a stored top image: one line naming top[5], exit 1, no .rrd written."""
    bad = tmp_path / "bad.hdf5"
    with Episode.open(episode) as ep:
        jpeg = ep.image_data("top", 5).tobytes()
    data = bytearray(episode.read_bytes())
    offset = data.find(jpeg)
    assert offset > 0 and data.count(jpeg) == 1
    data[offset + len(jpeg) // 2] ^= 0x5A
    bad.write_bytes(bytes(data))
    out = tmp_path / "out" / "bad.rrd"
    assert main(["episode", "view", str(bad), "--save", str(out)]) == 1
    err = capsys.readouterr().err
    assert "top[5]" in err and "Traceback" not in err, err
    assert list(out.parent.iterdir()) == []


class _Collect(RunSubscriber):
    def __init__(self):
        self.records, self.events = [], []

    def on_step(self, record):
        self.records.append(record)

    def on_event(self, event):
        self.events.append(event)


class _StalledStream:
    """A recording stream whose first log call waits until ``release`` is set (a stalled viewer)."""

    def __init__(self, inner):
        self.inner, self.release, self.stalled = inner, threading.Event(), threading.Event()

    def log(self, *args, **kwargs):
        if not self.release.is_set():
            self.stalled.set()
            assert self.release.wait(30)
        return self.inner.log(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_live_logger_never_makes_the_loop_wait(tmp_path):
    """With the worker stalled, on_step returns at once: steps past the queue are dropped and
    counted, events are kept; released, every queued step is logged, some without images."""
    controller = _controller(tmp_path)
    collect = _Collect()
    try:
        controller.run_episode(TraceParams(max_duration_s=0.5), timeout=60, subscribers=[collect])
    finally:
        controller.close()
    records = [r for r in collect.records if r.observation.complete]
    assert len(records) >= 12
    sink = RecordingSink(save=tmp_path / "stalled.rrd")
    logger = LiveRerunLogger(sink, queue_size=8, block=False)
    stream = logger.stream = _StalledStream(sink.stream)
    logger.on_step(records[0])
    assert stream.stalled.wait(30)  # the worker holds step 0 and waits
    for r in records[1:]:
        logger.on_step(r)  # returns at once: 7 more held (8 slots with step 0), the rest dropped
    for e in collect.events:
        logger.on_event(e)
    assert logger.dropped == len(records) - 8
    stream.release.set()
    logger.close()
    assert logger.logged == 8
    assert 0 < logger.images_skipped < 8  # behind at first: the plots stay whole, the cameras thin out
    rec = read_rrd(tmp_path / "stalled.rrd")
    assert len(rec[E.tcp_path("left")]) == 8 and len(rec[E.TOP]) == 8 - logger.images_skipped
    assert len(rec[E.EVENTS]) == len(collect.events)
