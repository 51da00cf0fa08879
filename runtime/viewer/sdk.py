"""Where a Rerun recording goes: an ``.rrd`` file (written atomically) or a running viewer.

rerun-sdk is the ``viewer`` extra: it is imported only here, inside functions, so every runtime
module imports without it and a missing SDK is one clear error naming the extra.

Choices: a recording is *saved* unless a viewer URL is given; then it is *streamed* (gRPC,
``rerun+http://HOST:PORT/proxy``, the viewer's default ``rerun+http://127.0.0.1:9876/proxy``).
The SDK connects in the background and would drop data silently when nothing listens, so
:func:`check_viewer_listening` first opens a TCP connection to the viewer's port and a refusal
is an error naming the URL. The file is written under a temporary name beside the final one
and renamed when the stream is flushed and closed, so a crash never leaves a truncated
recording under the final name (the project's rule for every file it writes).
"""
from __future__ import annotations

import os
import socket
import urllib.parse
import uuid
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any

from vitac.runtime.errors import InputError, VitacError

__all__ = ["ViewerUnavailable", "ViewerConnectError", "import_rerun", "check_viewer_listening", "RecordingSink",
           "DEFAULT_VIEWER_URL", "EXTRA_HINT"]

#: The Rerun viewer's default gRPC address.
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
EXTRA_HINT = "pip install vitac-tracing[viewer]"


class ViewerUnavailable(VitacError):
    """rerun-sdk is not installed (the ``viewer`` extra)."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"the Rerun viewer needs rerun-sdk, which cannot be imported ({reason}); "
                         f"install the viewer extra: `{EXTRA_HINT}`")


class ViewerConnectError(VitacError):
    """No Rerun viewer listens at the given URL.

    Attributes:
        url: the viewer URL. reason: what the connection attempt said.
    """

    def __init__(self, url: str, reason: str):
        self.url, self.reason = url, reason
        super().__init__(f"no Rerun viewer at {url} ({reason}): start one with `rerun`, or leave out "
                         "the viewer URL to save an .rrd file instead")


def import_rerun() -> ModuleType:
    """The ``rerun`` module.

    Raises:
        ViewerUnavailable: rerun-sdk is missing (names ``pip install vitac-tracing[viewer]``).
    """
    try:
        import rerun
    except ImportError as exc:
        raise ViewerUnavailable(str(exc)) from None
    return rerun


def check_viewer_listening(url: str, timeout_s: float = 1.0) -> None:
    """Open (and close) a TCP connection to the viewer's host and port.

    Args:
        url: ``rerun+http://HOST:PORT/proxy`` (``rerun://`` and ``rerun+https://`` too).
        timeout_s: connection timeout [s].

    Raises:
        InputError: the URL is not a Rerun gRPC URL with a host.
        ViewerConnectError: nothing accepts connections there.
    """
    parts = urllib.parse.urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise InputError("viewer URL", "rerun+http://HOST:PORT/proxy (or rerun://, rerun+https://)", repr(url))
    port = parts.port or (443 if parts.scheme == "rerun+https" else 9876)
    try:
        with socket.create_connection((parts.hostname, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ViewerConnectError(url, exc.strerror or str(exc)) from None


class RecordingSink:
    """One Rerun recording stream, saved to an ``.rrd`` file or streamed to a viewer.

    Use as a context manager: on a clean exit the stream is flushed and closed and the file
    renamed to its final name; on an exception the partial file is removed.

    Args:
        save: the ``.rrd`` file to write (exactly one of ``save`` and ``connect``).
        connect: a viewer URL to stream to (checked with :func:`check_viewer_listening`).
        recording_id: the recording's id (default a random UUID); the same id from several
            streams merges them into one recording in the viewer.
        name: the recording's display name.
        blueprint: send the default layout (:func:`~vitac.runtime.viewer.entities.default_blueprint`).

    Attributes:
        stream: the ``rerun.RecordingStream`` to log to. rr: the ``rerun`` module.
        target: the final file path or the URL, for messages.

    Raises:
        ViewerUnavailable: rerun-sdk is missing. ViewerConnectError: nothing listens at ``connect``.
        InputError: neither or both of ``save`` and ``connect``, or ``save`` not ending in ``.rrd``.
    """

    def __init__(self, *, save: str | Path | None = None, connect: str | None = None,
                 recording_id: str | None = None, name: str | None = None, blueprint: bool = True):
        if (save is None) == (connect is None):
            raise InputError("save/connect", "exactly one of an .rrd file and a viewer URL",
                             f"save={save!r}, connect={connect!r}")
        rr = import_rerun()
        from vitac.runtime.viewer.entities import APPLICATION_ID, default_blueprint

        self.rr = rr
        self.stream: Any = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or str(uuid.uuid4()))
        if name:
            self.stream.send_recording_name(name)
        layout = default_blueprint() if blueprint else None
        self._tmp: Path | None = None
        self.path: Path | None = None
        if save is not None:
            path = Path(save)
            if path.suffix != ".rrd":
                raise InputError("save", "a file name ending in .rrd", repr(str(path)))
            path.parent.mkdir(parents=True, exist_ok=True)
            self.path = path
            self._tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
            self.stream.save(self._tmp, default_blueprint=layout)
            self.target = str(path)
        else:
            check_viewer_listening(str(connect))
            self.stream.connect_grpc(str(connect), default_blueprint=layout)
            self.target = str(connect)
        self._closed = False

    def close(self, timeout_s: float = 60.0) -> Path | None:
        """Flush and close the stream; the final ``.rrd`` path (None when streaming). Idempotent.

        Args:
            timeout_s: the longest wait for the SDK to write or send what it holds [s].
        """
        if self._closed:
            return self.path
        self._closed = True
        self.stream.flush(timeout_sec=timeout_s)
        self.stream.disconnect()
        if self._tmp is not None and self.path is not None:
            os.replace(self._tmp, self.path)
        return self.path

    def abandon(self) -> None:
        """Close the stream and delete the partial file (nothing under the final name)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stream.disconnect()
        finally:
            if self._tmp is not None:
                self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "RecordingSink":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()
