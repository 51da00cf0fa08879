"""The daemon's recording service: one :class:`~vitac.runtime.teleop.recording.RecordingSession` at a time.

The leader (``teleop:`` in the daemon config, :mod:`vitac.runtime.teleop.factory`) is built and
connected on the first ``POST /v1/recording/start`` and kept. Recording and tracing share the
controller: a start of either while the other runs is a 409 with the state. With the
simulated operator a watcher ends the episode when the operator is done (a human presses stop).
"""
from __future__ import annotations

import threading
import time
from typing import Any

from vitac.runtime.teleop.recording import RecordingConfig, RecordingRefused, RecordingSession

__all__ = ["RecordingService"]


class RecordingService:
    """Recording on the daemon's controller.

    Args:
        controller: the daemon's tracing controller.
        teleop: the config's ``teleop`` section (leader, haptics, settings, recording defaults).
        subscribers: watchers of every recorded run (the view hub's capture-time stamps).
    """

    def __init__(self, controller, teleop: dict[str, Any], subscribers=()):
        self.controller, self.teleop = controller, dict(teleop or {})
        self.subscribers = tuple(subscribers)
        self.session: RecordingSession | None = None
        self._source = None
        self._lock = threading.Lock()
        self._watcher: threading.Thread | None = None

    def _leader_source(self):
        if self._source is None:
            from vitac.runtime.teleop.factory import build_leader_source

            self._source = build_leader_source(self.teleop, self.controller)
        return self._source

    def start(self, **overrides: Any) -> dict[str, Any]:
        """Start an episode (a new session when none is open or the open one is done, or the object changed)."""
        with self._lock:
            source = self._leader_source()
            defaults = dict(self.teleop.get("recording") or {})
            wanted = {**defaults, **{k: v for k, v in overrides.items() if v is not None}}
            s = self.session
            if s is None or s.state == "done" or any(getattr(s.config, k) != v for k, v in wanted.items()):
                if s is not None and s.state in ("recording", "review"):
                    raise RecordingRefused(f"recording is {s.state}: stop and save or discard the episode first")
                self.session = RecordingSession(self.controller, source, RecordingConfig(**wanted), self.subscribers)
            episode_id = self.session.start_episode()
            if getattr(source.leader, "finished", None) is not None:
                self._watcher = threading.Thread(target=self._watch, args=(self.session,), daemon=True,
                                                 name="vitac-recording-watch")
                self._watcher.start()
            return {"episode_id": episode_id, **self.session.status()}

    def _watch(self, session: RecordingSession) -> None:
        """The simulated operator is done -> stop the episode (it waits for save or discard)."""
        leader = self._source.leader
        while session.state == "recording":
            if leader.finished or self.controller.status().state.value != "running":
                try:
                    session.stop_episode()
                except RecordingRefused:
                    pass
                return
            time.sleep(0.05)

    def _open(self) -> RecordingSession:
        if self.session is None:
            raise RecordingRefused("no recording session: POST /v1/recording/start first")
        return self.session

    def stop(self) -> dict[str, Any]:
        session = self._open()
        if session.state == "recording":
            session.stop_episode()
        return session.status()

    def save(self, force: bool = False) -> dict[str, Any]:
        session = self._open()
        path = session.save(force=force)
        return {"path": path.name, **session.status()}

    def discard(self) -> dict[str, Any]:
        session = self._open()
        session.discard()
        return session.status()

    def status(self) -> dict[str, Any]:
        if self.session is None:
            return {"state": "none"}
        out = self.session.status()
        src = self._source
        if src is not None and src.feedback_log:
            _, fb = src.feedback_log[-1]
            out["haptics"] = {"intensity": fb.intensity, "pattern": fb.pattern}
        return out

    def close(self) -> None:
        if self._source is not None:
            self._source.leader.disconnect()
            if self._source.device is not None:
                self._source.device.close()
