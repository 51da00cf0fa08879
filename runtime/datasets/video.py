"""MP4 video files as LeRobot v3 writes and reads them: encode RGB frames, decode them back, stream info.

Encoding follows ``lerobot/datasets/video_utils.py`` of lerobot 0.4.4 (``encode_video_frames``,
``_get_codec_options``): pixel format ``yuv420p``, a key frame every ``g = 2`` frames (so a
seek lands at most one frame before the one asked for), ``crf`` quality, SVT-AV1 preset 12.
Frame ``j`` of a file has the presentation time ``j / fps`` [s] exactly (``pts = j`` in a
``1/fps`` time base; the MP4 muxer rescales it without loss for integer rates), which is what
LeRobot's frame lookup ``from_timestamp + timestamp`` (tolerance 1e-4 s) relies on.

Codec choice (docs/lerobot.md): ``libsvtav1`` (AV1) is LeRobot's default and what its
decoders (torchcodec, PyAV with libdav1d) and the hub's dataset viewer play; ``h264`` is the
fallback for players without AV1. yuv420p halves the chroma resolution: the tactile contact
extraction works on grey levels, so that costs it little (measured in the round-trip test).

PyAV (``av``) is imported lazily: it is the ``datasets`` extra.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.datasets.lerobot_error import LeRobotFormatError
from vitac.runtime.errors import InputError, describe_array

__all__ = ["VideoWriter", "decode_frames", "video_info", "require_av", "ENCODERS"]

#: Encoders this module drives -> their stream options besides ``g`` and ``crf``.
ENCODERS: dict[str, dict[str, str]] = {"libsvtav1": {"preset": "12"}, "h264": {}}


def require_av() -> Any:
    """``av`` (PyAV), imported lazily.

    Raises:
        LeRobotFormatError: PyAV is not installed (names the extra to install).
    """
    try:
        import av
    except ImportError:
        raise LeRobotFormatError("av", "import", "PyAV installed (`pip install vitac-tracing[datasets]`)",
                                 "not installed") from None
    return av


class VideoWriter:
    """Writes RGB frames to one MP4 file, frame ``j`` at ``j / fps`` [s]; a context manager.

    Args:
        path: the ``.mp4`` to write (its directory must exist).
        fps: frame rate [Hz], an integer as LeRobot's ``info.json`` requires.
        width, height: frame size [px]; even (yuv420p halves the chroma planes).
        vcodec: ``libsvtav1`` or ``h264``.
        crf: constant rate factor (lower = better quality, larger file; LeRobot's default 30).
        gop: key-frame interval [frames] (LeRobot's ``g``, default 2).

    Raises:
        InputError: an odd size, an unknown codec or a bad crf/gop.
    """

    def __init__(self, path: str | Path, fps: int, width: int, height: int, *, vcodec: str = "libsvtav1",
                 crf: int = 30, gop: int = 2):
        if vcodec not in ENCODERS:
            raise InputError("vcodec", f"one of {sorted(ENCODERS)}", repr(vcodec))
        if width % 2 or height % 2 or width < 2 or height < 2:
            raise InputError("video size", "even width and height (yuv420p)", f"{width}x{height} px")
        if not 0 <= crf <= 63:
            raise InputError("crf", "an integer in [0, 63]", repr(crf))
        if gop < 1:
            raise InputError("gop", "an integer >= 1 [frames]", repr(gop))
        av = require_av()
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner to stderr below "error"
        self.path, self.fps, self.size = Path(path), int(fps), (int(height), int(width))
        self._av = av
        self._container = av.open(str(self.path), "w")
        options = {"g": str(gop), "crf": str(crf), **ENCODERS[vcodec]}
        self._stream = self._container.add_stream(vcodec, rate=self.fps, options=options)
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, "yuv420p"
        self._stream.codec_context.time_base = Fraction(1, self.fps)
        self.n_frames = 0
        self.bytes_written = 0

    def write(self, rgb: np.ndarray) -> None:
        """Append one RGB uint8 ``(H, W, 3)`` frame of the writer's size."""
        a = np.asarray(rgb)
        if a.dtype != np.uint8 or a.shape != self.size + (3,):
            raise InputError("frame", f"RGB uint8 {self.size + (3,)}", describe_array(a))
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(a), format="rgb24")
        frame.pts = self.n_frames
        frame.time_base = Fraction(1, self.fps)
        self._mux(self._stream.encode(frame))
        self.n_frames += 1

    def _mux(self, packets: Any) -> None:
        for p in packets:
            self.bytes_written += p.size
            self._container.mux(p)

    def close(self) -> None:
        """Flush the encoder and close the file."""
        if self._container is not None:
            self._mux(self._stream.encode())
            self._container.close()
            self._container = None

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _open_video(path: str | Path) -> tuple[Any, Any]:
    """``(container, first video stream)`` of a video file (close the container when done).

    Raises:
        LeRobotFormatError: the file is missing, unreadable, or has no video stream.
    """
    av = require_av()
    path = Path(path)
    if not path.is_file():
        raise LeRobotFormatError(path, "file", "a video file", "missing")
    try:
        container = av.open(str(path))
    except av.FFmpegError as exc:
        raise LeRobotFormatError(path, "contents", "a readable video", f"unreadable ({exc})") from None
    if not container.streams.video:
        container.close()
        raise LeRobotFormatError(path, "streams", "a video stream", "none")
    return container, container.streams.video[0]


def decode_frames(path: str | Path, start_s: float = 0.0, end_s: float = float("inf")) -> Iterator[tuple[float, np.ndarray]]:
    """Decoded ``(time [s], RGB uint8 (H, W, 3))`` frames of the first video stream with
    ``start_s - 1/(2 fps) <= time < end_s - 1/(2 fps)``, in presentation order (seeks to the
    key frame at or before ``start_s``).

    Raises:
        LeRobotFormatError: the file is missing or not a readable video.
    """
    av = require_av()
    container, stream = _open_video(path)
    with container:
        half = 0.5 / float(stream.average_rate or stream.base_rate or 30)
        if start_s > 0:
            container.seek(max(0, int((start_s - half) / stream.time_base)), stream=stream, backward=True)
        try:
            for frame in container.decode(stream):
                t = float(frame.pts * frame.time_base)
                if t >= end_s - half:
                    break
                if t >= start_s - half:
                    yield t, frame.to_ndarray(format="rgb24")
        except av.FFmpegError as exc:
            raise LeRobotFormatError(path, "frames", "decodable video", f"a decode error ({exc})") from None


def video_info(path: str | Path) -> dict[str, Any]:
    """The stream facts LeRobot's ``get_video_info`` stores in ``info.json``, plus ``frames``.

    Raises:
        LeRobotFormatError: the file is missing or has no video stream.
    """
    container, s = _open_video(path)
    with container:
        return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
                "video.pix_fmt": s.pix_fmt, "video.is_depth_map": False, "video.fps": int(s.base_rate),
                "video.channels": 3, "has_audio": bool(container.streams.audio), "frames": int(s.frames)}

