"""Capture: OpenCV file source, replay, the latest-frame thread, stale and frozen detection."""
from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from vitac.runtime.camera import Camera, Frame
from vitac.runtime.capture import CaptureError, LatestFrameCapture, OpenCVCamera, ReplayCamera, StreamMonitor


def _frames(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, size=(n, 48, 64, 3), dtype=np.uint8)


def test_opencv_camera_reads_a_video_file_as_rgb_with_increasing_index(tmp_path):
    """A video file opens through cv2.VideoCapture; frames come back RGB (H, W, 3) with index 0, 1, 2..."""
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for i in range(5):
        img = np.zeros((48, 64, 3), np.uint8)
        img[..., 2] = 200  # red in RGB, written as BGR's last channel
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    cam = OpenCVCamera(str(path), name="top")
    frames = [cam.read() for _ in range(5)]
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert frames[0].image.shape == (48, 64, 3) and frames[0].image.dtype == np.uint8
    assert frames[0].image[..., 2].mean() > 150 and frames[0].image[..., 0].mean() < 50
    assert all(b.timestamp >= a.timestamp for a, b in zip(frames, frames[1:]))
    with pytest.raises(CaptureError, match="no frame"):
        cam.read()
    cam.stop()


def test_opencv_camera_refuses_a_missing_source_with_its_name(tmp_path):
    """Opening a missing file raises CaptureError naming the camera and the source."""
    cam = OpenCVCamera(str(tmp_path / "none.avi"), name="tactile")
    with pytest.raises(CaptureError, match="tactile.*none.avi"):
        cam.start()


def test_replay_camera_returns_recorded_frames_in_order_then_refuses():
    """Replay hands back each recorded frame with its timestamp, then raises when exhausted."""
    frames = _frames(3)
    cam = ReplayCamera(frames, np.array([0.0, 0.04, 0.07]), name="top")
    got = [cam.read() for _ in range(3)]
    assert all(np.array_equal(g.image, f) for g, f in zip(got, frames))
    assert [g.timestamp for g in got] == [0.0, 0.04, 0.07]
    with pytest.raises(CaptureError, match="exhausted"):
        cam.read()


def test_replay_camera_rejects_bad_frames():
    """Frames that are not RGB uint8 (T, H, W, 3) are refused with the shape in the message."""
    from vitac.runtime.errors import InputError

    with pytest.raises(InputError, match="float64"):
        ReplayCamera(np.zeros((2, 4, 4, 3)))


class _PacedCamera(Camera):
    """Delivers a new frame each time the test releases the gate."""

    name = "paced"

    def __init__(self):
        self.gate = threading.Semaphore(0)
        self.i = -1
        self.frames = _frames(10, seed=1)

    def read(self) -> Frame:
        if not self.gate.acquire(timeout=2.0):
            raise TimeoutError("no frame")
        self.i += 1
        return Frame(self.frames[self.i % 10], float(self.i), self.i)


def test_latest_frame_capture_keeps_only_the_newest_frame():
    """The capture thread keeps the newest frame; older ones are never handed out again."""
    cam = _PacedCamera()
    cap = LatestFrameCapture(cam)
    cap.start()
    try:
        for _ in range(3):
            cam.gate.release()
        f = cap.wait_for_frame(after_index=1, timeout=2.0)
        assert f is not None and f.index == 2
        assert cap.latest().index == 2
        cam.gate.release()
        assert cap.wait_for_frame(after_index=2, timeout=2.0).index == 3
    finally:
        cam.gate.release()
        cap.stop()


def test_monitor_reports_a_stale_stream_with_its_age():
    """A newest frame older than the timeout (or no frame at all) is 'stale'."""
    mon = StreamMonitor("top", stale_timeout_s=0.2, frozen_frames=5)
    img = _frames(1)[0]
    assert mon.check(Frame(img, 1.0, 0), now=1.1) is None
    problem = mon.check(Frame(img, 1.0, 0), now=1.35)
    assert problem.kind == "stale" and problem.age_s == pytest.approx(0.35) and "350 ms" in problem.message
    assert mon.check(None, now=2.0).kind == "stale"


def test_monitor_reports_a_frozen_stream_of_identical_new_frames():
    """Fresh timestamps over byte-identical images for N frames is 'frozen'; one changed pixel resets it."""
    mon = StreamMonitor("tactile", stale_timeout_s=1.0, frozen_frames=4)
    img = _frames(1)[0]
    verdicts = [mon.check(Frame(img, 0.1 * i, i), now=0.1 * i) for i in range(3)]
    assert verdicts == [None, None, None]
    changed = img.copy()
    changed[5, 7, 1] ^= 1
    assert mon.check(Frame(changed, 0.3, 3), now=0.3) is None
    assert mon.identical == 0
    verdicts = [mon.check(Frame(changed, 0.1 * i, i), now=0.1 * i) for i in range(4, 8)]
    assert verdicts[-1] is not None and verdicts[-1].kind == "frozen"
    assert verdicts[:2] == [None, None]


def test_replay_camera_in_realtime_mode_paces_and_restamps_like_a_live_camera():
    """realtime=True restamps frames with the live clock and keeps the index increasing across loops."""
    import time

    cam = ReplayCamera(_frames(2), name="top", fps=100.0, loop=True, realtime=True)
    t0 = time.monotonic()
    got = [cam.read() for _ in range(5)]
    assert [g.index for g in got] == [0, 1, 2, 3, 4]
    assert all(b.timestamp > a.timestamp for a, b in zip(got, got[1:]))
    assert got[0].timestamp >= t0 and np.array_equal(got[2].image, got[0].image)
