"""Errors of remote inference: the policy server refused, broke the protocol, or went away.

All derive from :class:`RemotePolicyError` (a :class:`~vitac.runtime.errors.ModelError`: to the
controller a server that cannot answer is a policy that cannot run). ``policy.predict``
raising one inside a trace ends it in the controller's ``policy_error`` fault, a controlled
stop whose message carries this error's text, which names the server's address.
"""
from __future__ import annotations

from vitac.runtime.errors import ModelError

__all__ = ["RemotePolicyError", "RemoteRefusedError", "ProtocolMismatchError"]


class RemotePolicyError(ModelError):
    """The policy server cannot be reached, answered with an error, timed out or went away.

    Attributes:
        url: the server's address (``ws://host:port``).
        reason: what happened, in words.
    """

    def __init__(self, url: str, reason: str):
        self.url, self.reason = url, reason
        super().__init__(f"policy server {url}: {reason}")


class RemoteRefusedError(RemotePolicyError):
    """The server refused the connection at the websocket handshake (bad or missing token).

    Attributes:
        status: the HTTP status of the refusal (401 unauthorised, 426 protocol mismatch...).
    """

    def __init__(self, url: str, status: int, reason: str):
        self.status = int(status)
        super().__init__(url, f"refused the connection (HTTP {status}): {reason}")


class ProtocolMismatchError(RemotePolicyError):
    """Client and server speak different versions of the remote-policy protocol.

    Attributes:
        local: the version this side speaks.
        remote: the version the other side announced (None when it announced none).
    """

    def __init__(self, url: str, local: int, remote: object):
        self.local, self.remote = int(local), remote
        super().__init__(url, f"protocol version mismatch: this client speaks vitac-remote/{local}, "
                              f"the server vitac-remote/{remote}; run the same vitac-tracing version on both sides")
