"""Structured logging for the daemon: one line per event, plain or JSON lines, repeats rate-limited."""
from __future__ import annotations

import json
import logging
import time
from collections import OrderedDict


class JsonLineFormatter(logging.Formatter):
    """``{"t": unix_s, "level": ..., "logger": ..., "msg": ..., **extra}`` per record."""

    def format(self, record: logging.LogRecord) -> str:
        doc = {"t": round(record.created, 3), "level": record.levelname, "logger": record.name,
               "msg": record.getMessage()}
        event = getattr(record, "event", None)
        if isinstance(event, dict):
            doc.update(event)
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc, default=str)


class RepeatLimiter(logging.Filter):
    """Lets at most ``burst`` records of one kind through per ``interval_s`` [s]; counts the rest.

    A kind is (logger, level, message template, exception type), so a flood of one
    traceback (an accept loop out of descriptors, a client error repeated per request)
    costs ``burst`` records per interval. The first record of a kind after a window in
    which some were suppressed carries the count: ``... [1234 similar suppressed in the
    last 10 s]``. At most ``max_kinds`` kinds are tracked (the oldest forgotten first).
    """

    def __init__(self, burst: int = 10, interval_s: float = 10.0, max_kinds: int = 1024):
        super().__init__()
        self.burst, self.interval_s, self.max_kinds = burst, interval_s, max_kinds
        #: kind -> [window start (monotonic) [s], records let through, records suppressed]
        self._kinds: OrderedDict[tuple, list] = OrderedDict()
        self.suppressed_total = 0

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[0].__name__ if record.exc_info and record.exc_info[0] else None
        kind = (record.name, record.levelno, str(record.msg), exc)
        now = time.monotonic()
        state = self._kinds.get(kind)
        if state is None:
            state = self._kinds[kind] = [now, 0, 0]
            while len(self._kinds) > self.max_kinds:
                self._kinds.popitem(last=False)
        if now - state[0] >= self.interval_s:
            if state[2]:
                record.msg = f"{record.msg} [{state[2]} similar suppressed in the last {now - state[0]:.0f} s]"
            state[:] = [now, 0, 0]
        if state[1] < self.burst:
            state[1] += 1
            return True
        state[2] += 1
        self.suppressed_total += 1
        return False


def configure_logging(json_lines: bool, level: str = "INFO") -> None:
    """Route all logging to stderr, one line per record, repeats rate-limited (:class:`RepeatLimiter`)."""
    handler = logging.StreamHandler()
    if json_lines:
        handler.setFormatter(JsonLineFormatter())
    else:
        logging.Formatter.converter = time.gmtime
        handler.setFormatter(logging.Formatter("%(asctime)sZ %(levelname)s %(name)s: %(message)s"))
    handler.addFilter(RepeatLimiter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
