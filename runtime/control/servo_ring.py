"""The servo process's shared-memory ring: one row per servo tick, written by the child, read by the parent.

Layout (float64): an int64 tick counter, then :data:`RING_ROWS` rows of
``[t, serial, stopping, at_rest, commanded, link_ok, feedback_time, q (n), dq (n),
q_measured (n), dq_measured (n)]``. ``t`` is the ``time.perf_counter`` time the command was
produced (``CLOCK_MONOTONIC``, the same clock in both processes on Linux) and ``serial``
the last parent message applied. The child writes the row, then the counter, so a reader
that reads the counter first never sees a half-written row; with 4096 rows (16 s at
250 Hz) the parent can fall behind by seconds without losing one.

After the rows, a *failure slot*: the child's last error message (why the link went down,
a robot command that raised, the exception that ended its loop) as an int64 sequence
number, an int64 length and :data:`FAILURE_BYTES` of UTF-8. It is shared memory, not the
pipe, so writing it never blocks the servo loop and the parent can read it after the child
died. The sequence is odd while the child writes (a seqlock): the reader retries.
"""
from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["RING_ROWS", "HEAD_COLUMNS", "FAILURE_BYTES", "ServoRecord", "ring_bytes", "ring_arrays", "write_row",
           "read_row", "failure_arrays", "write_failure", "read_failure"]

#: rows in the shared ring (16 s at 250 Hz)
RING_ROWS = 4096
#: columns before the joint vectors: time, serial, stopping, at_rest, commanded, link_ok, feedback time
HEAD_COLUMNS = 7
#: bytes of the failure message slot (longer messages are cut)
FAILURE_BYTES = 1024


@dataclasses.dataclass(frozen=True)
class ServoRecord:
    """One servo tick as the child produced it.

    Attributes:
        time_s: ``perf_counter`` time the command was produced [s].
        serial: serial of the last parent message the child had applied.
        stopping: the stream was decelerating to rest.
        at_rest: streamed velocity and acceleration were zero.
        position: (n,) command [rad].
        velocity: (n,) command [rad/s].
        commanded: the child sent (or produced) a command in this row (False while paused).
        link_ok: the child's robot link was up (always True without a robot).
        feedback_time_s: ``time.monotonic`` of the newest robot feedback [s] (NaN without a robot).
        measured_position: (n,) robot feedback [rad] (NaN without a robot).
        measured_velocity: (n,) [rad/s] (NaN without a robot).
    """

    time_s: float
    serial: int
    stopping: bool
    at_rest: bool
    position: np.ndarray
    velocity: np.ndarray
    commanded: bool = True
    link_ok: bool = True
    feedback_time_s: float = float("nan")
    measured_position: np.ndarray | None = None
    measured_velocity: np.ndarray | None = None


def ring_bytes(n: int, rows: int = RING_ROWS) -> int:
    """Size of the shared segment for ``n`` joints [bytes]."""
    return 8 + rows * (HEAD_COLUMNS + 4 * n) * 8 + 16 + FAILURE_BYTES


def ring_arrays(buf, n: int, rows: int = RING_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """The counter (1,) int64 and the ring (rows, 7 + 4n) float64 views of a shared buffer."""
    counter = np.ndarray((1,), dtype=np.int64, buffer=buf, offset=0)
    ring = np.ndarray((rows, HEAD_COLUMNS + 4 * n), dtype=np.float64, buffer=buf, offset=8)
    return counter, ring


def write_row(row: np.ndarray, n: int, head: tuple, q_cmd, dq_cmd, q_meas, dq_meas) -> None:
    """Fill one ring row in place (the child)."""
    row[:HEAD_COLUMNS] = head
    row[HEAD_COLUMNS:HEAD_COLUMNS + n] = q_cmd
    row[HEAD_COLUMNS + n:HEAD_COLUMNS + 2 * n] = dq_cmd
    row[HEAD_COLUMNS + 2 * n:HEAD_COLUMNS + 3 * n] = q_meas
    row[HEAD_COLUMNS + 3 * n:] = dq_meas


def read_row(r: np.ndarray, n: int) -> ServoRecord:
    """One copied ring row as a record (the parent)."""
    h = HEAD_COLUMNS
    return ServoRecord(float(r[0]), int(r[1]), bool(r[2]), bool(r[3]), r[h:h + n], r[h + n:h + 2 * n], bool(r[4]),
                       bool(r[5]), float(r[6]), r[h + 2 * n:h + 3 * n], r[h + 3 * n:])


def failure_arrays(buf, n: int, rows: int = RING_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """The failure slot's (2,) int64 [sequence, length] and (FAILURE_BYTES,) uint8 views."""
    offset = 8 + rows * (HEAD_COLUMNS + 4 * n) * 8
    head = np.ndarray((2,), dtype=np.int64, buffer=buf, offset=offset)
    text = np.ndarray((FAILURE_BYTES,), dtype=np.uint8, buffer=buf, offset=offset + 16)
    return head, text


def write_failure(head: np.ndarray, text: np.ndarray, message: str) -> None:
    """Store ``message`` in the failure slot (the child; cut to :data:`FAILURE_BYTES`)."""
    data = message.encode("utf-8", "replace")[:FAILURE_BYTES]
    head[0] += 1                  # odd: being written
    text[:len(data)] = np.frombuffer(data, dtype=np.uint8)
    head[1] = len(data)
    head[0] += 1                  # even: complete


def read_failure(head: np.ndarray, text: np.ndarray) -> str | None:
    """The failure slot's message (the parent), None when the child never wrote one."""
    for _ in range(100):
        seq = int(head[0])
        if seq % 2:
            continue
        data = bytes(text[:int(head[1])])
        if int(head[0]) == seq:
            return None if seq == 0 else data.decode("utf-8", "replace")
    return None
