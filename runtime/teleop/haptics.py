"""The haptic device contract: per-arm vibration commands for the operator (paper IV-A, eq. 1).

A device turns a :class:`~vitac.runtime.teleop.leader.Feedback` (per-arm intensity in
[0, 1] and pattern) into motor drive. Backends must switch the motors off by themselves
when commands stop arriving (a crashed host must not leave a motor running), and raise
:class:`~vitac.runtime.teleop.leader.LeaderError` (port, reason) when the device fails.
"""
from __future__ import annotations

import abc

from vitac.runtime.teleop.leader import Feedback

__all__ = ["HapticDevice"]


class HapticDevice(abc.ABC):
    """Vibration motors on the leader's grippers.

    Attributes:
        port: the device it talks to.
        sent: count of commands sent (telemetry).
    """

    port: str = ""
    sent: int = 0

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the device; raises LeaderError (port and reason)."""

    @abc.abstractmethod
    def send(self, feedback: Feedback) -> None:
        """Command both arms' motors now (call at least every ``keepalive_s``; see the backend)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Motors off, release the device; idempotent."""
