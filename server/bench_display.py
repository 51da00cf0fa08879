"""Display image latency of the teleoperation page: a frame's capture to its arrival at the viewer.

The daemon stamps every MJPEG part of a run started with ``subscribers=[view_hub.stamps]``
with ``X-Frame-Time``: the frame's capture time on the host's ``time.monotonic`` clock
(:class:`~vitac.server.view_hub.FrameStamps`: the controller's frame timestamp, taken as an
age on the plant clock at the policy step). Two viewers on the same host compare it with
their own clock when a part has arrived whole:

- :func:`read_latencies`: a raw loopback socket (:mod:`vitac.server.bench_clients`' kind),
  ``time.monotonic`` when the part's last JPEG byte has been read;
- :func:`browser_latencies`: a page in Chromium reading the stream with ``fetch`` and drawing
  each JPEG onto a canvas, ``performance.now()`` after the draw (so decode and draw are in),
  mapped onto ``time.monotonic`` by bracketing one ``performance.now()`` call.

What the figure contains: the wait for the next policy step's observation after the exposure
(up to one policy period), the hub's poll phase (up to one ``1 / stream_fps``), the JPEG
encode, the event loop, loopback TCP; for the browser also decode and draw. Not the display's
own refresh. :func:`display_latency` runs all of it on the real-time simulator.
"""
from __future__ import annotations

import contextlib
import socket
import tempfile
import time
from typing import Any, Callable

import numpy as np

__all__ = ["display_latency", "read_latencies", "browser_latencies", "latency_summary", "BROWSER_JS"]


def latency_summary(samples_s: list[float]) -> dict[str, Any]:
    """``{frames, median_ms, p90_ms, p99_ms, max_ms, min_ms}`` of latencies [s]."""
    if not samples_s:
        return {"frames": 0, "median_ms": None, "p90_ms": None, "p99_ms": None, "max_ms": None, "min_ms": None}
    ms = np.asarray(samples_s, dtype=float) * 1e3
    return {"frames": int(ms.size), "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()), "min_ms": float(ms.min())}


class _PartReader:
    """Splits an MJPEG reply (chunked or not) into parts; notes ``clock()`` when each is whole."""

    def __init__(self, clock: Callable[[], float]):
        self.clock = clock
        self.status = 0
        self.chunked = False
        self._raw = b""        # undecoded transfer bytes
        self._body = b""       # de-chunked body bytes not yet parsed into parts
        self.latencies: list[float] = []
        self.first_latencies: list[float] = []   # the first arrival of each distinct capture
        self.unstamped = 0
        self._last_stamp = None

    def feed(self, data: bytes) -> None:
        now = self.clock()
        self._raw += data
        if not self.status:
            head, sep, rest = self._raw.partition(b"\r\n\r\n")
            if not sep:
                return
            lines = head.split(b"\r\n")
            self.status = int(lines[0][9:12])
            self.chunked = any(h.lower().startswith(b"transfer-encoding:") and b"chunked" in h.lower()
                               for h in lines[1:])
            self._raw = rest
        if self.chunked:
            while True:
                size_line, sep, rest = self._raw.partition(b"\r\n")
                if not sep:
                    break
                size = int(size_line.split(b";")[0], 16)
                if len(rest) < size + 2:
                    break
                self._body += rest[:size]
                self._raw = rest[size + 2:]
        else:
            self._body, self._raw = self._body + self._raw, b""
        self._parts(now)

    def _parts(self, now: float) -> None:
        while True:
            start = self._body.find(b"--")
            if start < 0:
                return
            head_end = self._body.find(b"\r\n\r\n", start)
            if head_end < 0:
                return
            headers = {}
            for line in self._body[start:head_end].split(b"\r\n")[1:]:
                k, _, v = line.partition(b":")
                headers[k.strip().lower()] = v.strip()
            length = int(headers.get(b"content-length", b"0"))
            end = head_end + 4 + length
            if len(self._body) < end:
                return
            stamp = headers.get(b"x-frame-time")
            if stamp is None:
                self.unstamped += 1
            else:
                self.latencies.append(now - float(stamp))
                if stamp != self._last_stamp:
                    self.first_latencies.append(now - float(stamp))
                self._last_stamp = stamp
            self._body = self._body[end:]


def read_latencies(port: int, path: str, token: str | None, seconds: float,
                   timeout_s: float = 5.0) -> tuple[list[float], list[float], int]:
    """Read ``GET path`` on loopback ``port`` for ``seconds`` [s]: (latency of every stamped part
    [s], of each distinct capture's first part [s] (a part repeats the last capture when the hub
    polls before the next policy step), parts without a stamp).

    Raises:
        RuntimeError: the stream was refused or did not answer.
    """
    reader = _PartReader(time.monotonic)
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        auth = f"Authorization: Bearer {token}\r\n" if token else ""
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}\r\n".encode())
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            sock.settimeout(max(0.01, min(left, timeout_s)))
            try:
                data = sock.recv(262144)
            except socket.timeout:
                continue
            if not data:
                break
            reader.feed(data)
            if reader.status and reader.status != 200:
                raise RuntimeError(f"GET {path}: HTTP {reader.status}")
    if reader.status != 200:
        raise RuntimeError(f"GET {path}: no 200 reply within {seconds} s (status {reader.status})")
    return reader.latencies, reader.first_latencies, reader.unstamped


#: page script: read the MJPEG stream with fetch, draw each JPEG on a canvas, keep
#: [X-Frame-Time, performance.now() after the draw]; resolves with those pairs.
BROWSER_JS = r"""
(async (url, token, seconds) => {
  const out = [], canvas = document.createElement("canvas"), g = canvas.getContext("2d");
  const ctl = new AbortController(), end = performance.now() + seconds * 1000;
  const r = await fetch(url, {headers: token ? {Authorization: "Bearer " + token} : {}, signal: ctl.signal});
  if (!r.ok) throw new Error("HTTP " + r.status);
  const reader = r.body.getReader(), dec = new TextDecoder("latin1");
  let buf = new Uint8Array(0);
  const find = (a, pat, from) => {
    outer: for (let i = from; i <= a.length - pat.length; i++) {
      for (let j = 0; j < pat.length; j++) if (a[i + j] !== pat[j]) continue outer;
      return i;
    }
    return -1;
  };
  const CRLF2 = [13, 10, 13, 10];
  try {
    while (performance.now() < end) {
      const {value, done} = await reader.read();
      if (done) break;
      const b = new Uint8Array(buf.length + value.length); b.set(buf); b.set(value, buf.length); buf = b;
      while (true) {
        const start = find(buf, [45, 45], 0); if (start < 0) break;
        const he = find(buf, CRLF2, start); if (he < 0) break;
        const head = dec.decode(buf.subarray(start, he));
        const len = parseInt((/content-length:\s*(\d+)/i.exec(head) || [0, "0"])[1], 10);
        const stamp = /x-frame-time:\s*([0-9.]+)/i.exec(head);
        if (buf.length < he + 4 + len) break;
        const jpeg = buf.slice(he + 4, he + 4 + len);
        buf = buf.slice(he + 4 + len);
        const bmp = await createImageBitmap(new Blob([jpeg], {type: "image/jpeg"}));
        canvas.width = bmp.width; canvas.height = bmp.height; g.drawImage(bmp, 0, 0);
        g.getImageData(0, 0, 1, 1);  // the draw has happened
        if (stamp) out.push([parseFloat(stamp[1]), performance.now()]);
      }
    }
  } finally { ctl.abort(); }
  return out;
})
"""


def browser_latencies(evaluate: Callable[[str], Any], url: str, token: str | None,
                      seconds: float) -> list[float]:
    """Latencies [s] of the parts a browser page drew (:data:`BROWSER_JS`).

    Args:
        evaluate: runs a JS expression in a page of the daemon's origin and returns its value
            (awaiting promises), e.g. a CDP ``Runtime.evaluate`` with ``awaitPromise``.
        url: the stream's path (``/v1/stream/top.mjpg``).
        token: the bearer token.
        seconds: how long to read [s].
    """
    import json

    offsets = []
    for _ in range(5):  # performance.now() [ms] -> time.monotonic() [s]: the tightest bracket wins
        t0 = time.monotonic()
        p = float(evaluate("performance.now()"))
        t1 = time.monotonic()
        offsets.append((t1 - t0, (t0 + t1) / 2 - p / 1e3))
    offset = min(offsets)[1]
    pairs = evaluate(f"{BROWSER_JS}({json.dumps(url)}, {json.dumps(token)}, {float(seconds)})")
    return [p_ms / 1e3 + offset - stamp for stamp, p_ms in pairs]


def display_latency(seconds: float = 6.0, views: tuple[str, ...] = ("top", "tactile"), stream_fps: float = 30.0,
                    image_size: int = 128, obj: str = "cable",
                    browser_evaluate: Callable[[str, str], Any] | None = None) -> dict[str, Any]:
    """Capture-to-viewer latency of the camera views on a real-time simulated trace.

    The daemon's app (``build_app``, uvicorn as ``vitac serve`` configures it) runs in this
    process around the real-time simulator with the scripted expert; for each view and viewer
    (the raw socket, then the browser if given) one trace runs with the view hub's stamps
    while that viewer reads the view for ``seconds``.

    Args:
        seconds: reading time per view [s].
        views: the views measured.
        stream_fps: the MJPEG rate ``api.stream_fps`` [Hz] (the paper's 30 Hz by default).
        image_size: the simulator's image size [px].
        obj: the simulated object.
        browser_evaluate: optional ``(base_url, expression) -> value``: evaluates a JS
            expression in a browser page opened on ``base_url`` (the page must be of the
            daemon's origin); given, each view is also measured in that browser.

    Returns:
        ``{"client": {view: summary}, "browser": {view: summary} (when measured), "config": {...}}``
        with each summary as :func:`latency_summary` (every part the viewer got); the client's also
        has ``unstamped`` parts and ``new_frames``: the summary over each capture's first part.
    """
    from vitac.runtime.config import build_config
    from vitac.runtime.control import TraceParams, build_sim_controller
    from vitac.server.config import DaemonConfig
    from vitac.server.connections import ConnectionLimits
    from vitac.server.daemon import serving_in_thread
    from vitac.server.main import build_app

    token = "bench-token-0123456789abcdef"
    episodes = tempfile.mkdtemp(prefix="vitac-bench-display-")
    controller = build_sim_controller(obj, policy="expert", episodes_dir=episodes, realtime=True,
                                      image_size=image_size, config={"deadline_fault": False, "record": False})
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = build_config(DaemonConfig, {"api": {"port": port, "token": token, "stream_fps": stream_fps}})
    app = build_app(controller, config, token)
    limits = ConnectionLimits(config.api.max_connections, config.api.header_timeout_s)
    serving = contextlib.ExitStack()
    serving.enter_context(serving_in_thread(app, config, limits, name="vitac-bench-display", host="127.0.0.1"))
    found: dict[str, dict[str, Any]] = {"client": {}, "browser": {}}
    base = f"http://127.0.0.1:{port}"
    viewers = ("client", "browser") if browser_evaluate is not None else ("client",)
    try:
        for view in views:
            for viewer in viewers:  # one trace each, so none ends (completion) mid-measurement
                controller.start(TraceParams(max_duration_s=seconds + 10, completion_threshold=1.0),
                                 subscribers=[app.state.view_hub.stamps])
                try:
                    time.sleep(0.5)  # past priming: the run's views are on screen
                    path = f"/v1/stream/{view}.mjpg"
                    if viewer == "client":
                        lat, first, unstamped = read_latencies(port, path, token, seconds)
                        doc = {**latency_summary(lat), "unstamped": unstamped, "new_frames": latency_summary(first)}
                    else:
                        doc = latency_summary(browser_latencies(lambda e: browser_evaluate(base, e), path, token,
                                                                seconds))
                    st = controller.status()
                    doc["trace_running_throughout"] = st.state.value == "running"
                    doc["policy_hz"] = st.rates.get("policy_hz")
                    found[viewer][view] = doc
                finally:
                    controller.stop()
                    controller.wait(30)
    finally:
        serving.close()
        controller.close()
    out: dict[str, Any] = {"client": found["client"],
                           "config": {"seconds_per_view": seconds, "stream_fps": stream_fps, "image_size": image_size,
                                      "object": obj, "policy": "scripted expert"}}
    if found["browser"]:
        out["browser"] = found["browser"]
    return out
