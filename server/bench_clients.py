"""Loopback stream clients for the API bench and tests: many SSE and MJPEG readers in one thread.

Raw sockets and one selector, so a few dozen clients cost the measuring process almost
nothing and every client is a real TCP connection with its own source address if wanted
(any 127.0.0.0/8 address is local on Linux).
"""
from __future__ import annotations

import selectors
import socket
import time
from dataclasses import dataclass, field

JPEG_PART = b"Content-Type: image/jpeg"


@dataclass
class StreamClient:
    """One open stream: its socket, reply status and what it has read.

    Attributes:
        kind: ``sse`` or ``mjpeg``.
        status: HTTP status of the reply (0 before the head arrived).
        frames: JPEG parts received (MJPEG) or ``event:`` lines (SSE) after the reply head.
    """

    kind: str
    sock: socket.socket
    status: int = 0
    frames: int = 0
    _buf: bytes = field(default=b"", repr=False)

    def feed(self, data: bytes) -> None:
        mark = JPEG_PART if self.kind == "mjpeg" else b"event: "
        buf = self._buf + data
        if not self.status:
            head, sep, rest = buf.partition(b"\r\n\r\n")
            if not sep:
                self._buf = buf
                return
            self.status = int(head[9:12])
            buf = rest
        self.frames += buf.count(mark)
        self._buf = buf[-(len(mark) - 1):]


def open_stream(port: int, path: str, kind: str, token: str | None = None, source: str = "127.0.0.1",
                timeout_s: float = 5.0) -> StreamClient:
    """Connect from ``source`` and send ``GET path`` (bearer ``token`` if given)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    sock.bind((source, 0))
    sock.connect(("127.0.0.1", port))
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}\r\n".encode())
    return StreamClient(kind, sock)


def read_status(client: StreamClient, timeout_s: float = 5.0) -> int:
    """Block until ``client``'s reply head has arrived; its status."""
    deadline = time.monotonic() + timeout_s
    while not client.status and time.monotonic() < deadline:
        data = client.sock.recv(65536)
        if not data:
            break
        client.feed(data)
    return client.status


def pump(clients: list[StreamClient], seconds: float) -> None:
    """Read every client for ``seconds`` [s], counting frames (one thread, one selector)."""
    sel = selectors.DefaultSelector()
    for c in clients:
        c.sock.setblocking(False)
        sel.register(c.sock, selectors.EVENT_READ, c)
    end = time.monotonic() + seconds
    try:
        while (left := end - time.monotonic()) > 0:
            for key, _ in sel.select(min(left, 0.5)):
                client: StreamClient = key.data
                try:
                    data = client.sock.recv(262144)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                if not data:
                    sel.unregister(client.sock)
                    continue
                client.feed(data)
    finally:
        sel.close()


def close_all(clients: list[StreamClient]) -> None:
    for c in clients:
        c.sock.close()
