"""End-to-end latency of the loop: from a chunk's camera frame to the first servo command that uses it.

At every observation the run notes the wall-clock instant its newest frame was captured
(``perf_counter`` now minus the frame's age on the plant clock). When a new chunk takes
over, the latency is *armed* with that chunk's frame; the next servo command that carries
the chunk (for the servo process: the first row past the serial of the message that sent
it) closes the measurement on both clocks:

- plant clock: ``t_command - t_frame`` [s] (deterministic on the simulated clock);
- wall clock: ``perf_counter`` at the command minus the frame's wall instant [s] (the
  bench's figure on a real-time run).
"""
from __future__ import annotations

__all__ = ["EndToEndLatency"]

#: observations whose frame instant is kept (about two seconds at 30 Hz)
_KEEP_FRAMES = 64


class EndToEndLatency:
    """Frame-to-command latency samples of one run.

    Attributes:
        samples_s: plant-clock latencies [s].
        wall_samples_s: wall-clock latencies [s].
        last_ms: the newest plant-clock latency [ms], None before one.
    """

    def __init__(self) -> None:
        self.samples_s: list[float] = []
        self.wall_samples_s: list[float] = []
        self.last_ms: float | None = None
        self._frame_wall: dict[int, float] = {}
        self._frame_time: float | None = None
        self._wall_start: float | None = None
        self._after_serial = -1

    def note_frame(self, step: int, wall_instant: float) -> None:
        """Step ``step``'s newest frame was captured at ``wall_instant`` (``perf_counter``) [s]."""
        self._frame_wall[step] = wall_instant
        if len(self._frame_wall) > _KEEP_FRAMES:
            self._frame_wall.pop(next(iter(self._frame_wall)))

    def arm(self, frame_step: int, frame_time: float, after_serial: int = -1) -> None:
        """A chunk observed at ``frame_step`` (frame captured at plant time ``frame_time`` [s])
        takes over; its first command is the first one past message ``after_serial``."""
        self._frame_time = frame_time
        self._wall_start = self._frame_wall.get(frame_step)
        self._after_serial = after_serial

    def on_command(self, plant_now: float, wall_now: float, serial: int | None = None) -> None:
        """A command left at plant time ``plant_now`` and ``perf_counter`` time ``wall_now`` [s]."""
        if self._frame_time is None or (serial is not None and serial <= self._after_serial):
            return
        e2e = plant_now - self._frame_time
        self.samples_s.append(e2e)
        self.last_ms = e2e * 1e3
        self._frame_time = None
        if self._wall_start is not None:
            self.wall_samples_s.append(wall_now - self._wall_start)
            self._wall_start = None
