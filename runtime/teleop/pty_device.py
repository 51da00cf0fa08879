"""A fake serial device on a pseudo-terminal: the hardware edge of the teleoperation tests.

The driver under test opens :attr:`PtyDevice.path` (the pty's slave end, raw mode) exactly as
it would open ``/dev/ttyUSB0``; the device's own thread answers on the master end, speaking
the real wire protocol. Subclasses call :meth:`_start_pty` at the end of ``__init__`` with
their serving loop, which runs until :meth:`close` sets ``_stop``.
"""
from __future__ import annotations

import os
import threading
import tty
from collections.abc import Callable

__all__ = ["PtyDevice"]


class PtyDevice:
    """Pty pair, serving thread, close and context manager shared by the fake devices."""

    path: str

    def _start_pty(self, name: str, serve: Callable[[], None]) -> None:
        """Open the pty pair (slave in raw mode) and start ``serve`` on a daemon thread ``name``."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=serve, name=name, daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the serving thread and close both ends (idempotent)."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):  # noqa: ANN204 - the subclass
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
