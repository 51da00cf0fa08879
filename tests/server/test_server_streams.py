"""Event streams cannot starve the camera views, and stream clients are capped per client
address and in total (429 / 503), their slots given back when they leave."""
from __future__ import annotations

import time

import pytest

from server_harness import TOKEN, running_app, sim_config
from vitac.server.bench_clients import close_all, open_stream, pump, read_status

SECONDS = 3.0


def _port(running) -> int:
    return int(running.base.rsplit(":", 1)[1])


def _wait_open(slots, n: int, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while slots.open != n and time.monotonic() < deadline:
        time.sleep(0.02)
    assert slots.open == n, f"{slots.open} {slots.kind} open, expected {n}"


def test_many_event_streams_leave_the_mjpeg_rate_unchanged(tmp_path):
    """12 SSE clients (twice the default thread pool of this machine) beside 2 MJPEG clients:
    each MJPEG client still gets at least 70 % of the frames it gets alone."""
    config = sim_config(tmp_path, api={"stream_fps": 10, "sse_clients_per_peer": 16, "sse_clients_max": 32})
    with running_app(config) as running:
        port = _port(running)
        alone = [open_stream(port, "/v1/stream/top.mjpg", "mjpeg", TOKEN) for _ in range(2)]
        pump(alone, SECONDS)
        close_all(alone)
        sse = [open_stream(port, "/v1/events", "sse") for _ in range(12)]
        mjpeg = [open_stream(port, "/v1/stream/top.mjpg", "mjpeg", TOKEN) for _ in range(2)]
        try:
            pump(sse + mjpeg, SECONDS)
        finally:
            close_all(sse + mjpeg)
    assert all(c.status == 200 for c in alone + sse + mjpeg)
    alone_frames = min(c.frames for c in alone)
    assert alone_frames >= 0.5 * 10 * SECONDS, alone_frames
    assert min(c.frames for c in mjpeg) >= 0.7 * alone_frames, ([c.frames for c in mjpeg], alone_frames)


@pytest.fixture(scope="module")
def capped(tmp_path_factory):
    config = sim_config(tmp_path_factory.mktemp("episodes"),
                        api={"sse_clients_max": 4, "sse_clients_per_peer": 2, "sse_clients_reserved": 1,
                             "stream_clients_max": 3, "stream_clients_per_peer": 2})
    with running_app(config) as running:
        yield running


def test_event_streams_are_capped_per_client_and_in_total(capped):
    """Two SSE streams per address, then 429; anonymous clients get the total less the
    reserve, then 503; a client with the token takes the reserved slot; leaving frees slots."""
    port, slots = _port(capped), capped.app.state.sse_slots
    opened = [open_stream(port, "/v1/events", "sse", source="127.0.0.2") for _ in range(2)]
    try:
        assert [read_status(c) for c in opened] == [200, 200]
        over = open_stream(port, "/v1/events", "sse", source="127.0.0.2")
        assert read_status(over) == 429
        over.sock.close()
        opened.append(open_stream(port, "/v1/events", "sse", source="127.0.0.3"))
        assert read_status(opened[-1]) == 200
        anonymous = open_stream(port, "/v1/events", "sse", source="127.0.0.4")
        assert read_status(anonymous) == 503  # 3 open = 4 less the one reserved
        anonymous.sock.close()
        wrong = open_stream(port, "/v1/events", "sse", token="wrong-token-wrong-token", source="127.0.0.4")
        assert read_status(wrong) == 403
        wrong.sock.close()
        trusted = open_stream(port, "/v1/events", "sse", token=TOKEN, source="127.0.0.4")
        opened.append(trusted)
        assert read_status(trusted) == 200
        _wait_open(slots, 4)
    finally:
        close_all(opened)
    _wait_open(slots, 0)
    again = open_stream(port, "/v1/events", "sse", source="127.0.0.2")
    try:
        assert read_status(again) == 200
    finally:
        again.sock.close()
    _wait_open(slots, 0)


def test_camera_streams_are_capped_per_client_and_in_total(capped):
    """Two MJPEG views per address, then 429; three in total, then 503; slots come back."""
    port, slots = _port(capped), capped.app.state.stream_slots
    opened = [open_stream(port, "/v1/stream/top.mjpg", "mjpeg", TOKEN, source="127.0.0.5"),
              open_stream(port, "/v1/stream/tactile.mjpg", "mjpeg", TOKEN, source="127.0.0.5")]
    try:
        assert [read_status(c) for c in opened] == [200, 200]
        over = open_stream(port, "/v1/stream/top.mjpg", "mjpeg", TOKEN, source="127.0.0.5")
        assert read_status(over) == 429
        over.sock.close()
        opened.append(open_stream(port, "/v1/stream/top.mjpg", "mjpeg", TOKEN, source="127.0.0.6"))
        assert read_status(opened[-1]) == 200
        full = open_stream(port, "/v1/stream/top.mjpg", "mjpeg", TOKEN, source="127.0.0.7")
        assert read_status(full) == 503
        full.sock.close()
    finally:
        close_all(opened)
    _wait_open(slots, 0)
