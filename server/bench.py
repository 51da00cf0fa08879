"""``vitac bench api``: /v1/status latency under 100 concurrent pollers during a simulated
trace, the servo loop's period with and without that load and with 4 clients polling ``GET
/v1/episodes`` of 1,000 episodes (200 with ``--quick``), the API's answer time with N
idle peers (up to and past ``api.max_connections``), and the MJPEG frame rate per client
with 50 SSE clients beside 20 MJPEG clients vs without them.

The daemon (uvicorn configured as ``vitac serve`` configures it + the real-time simulated
controller, scripted-expert policy) runs in this process, as on the robot; the pollers run
in a separate process (they are clients), each looping ``GET /v1/status`` on a keep-alive
connection for the trace's duration. Idle peers and stream clients are raw loopback sockets
in this process (:mod:`vitac.server.bench_clients`), stream clients from several 127.0.0.x
source addresses so the per-client caps (default config) are not what is measured.
"""
from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import textwrap
import time
from typing import Any

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise

POLLER = textwrap.dedent("""
    import asyncio, json, sys, time, httpx
    url, n, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    async def poll(client, out, end):
        while time.monotonic() < end:
            t = time.perf_counter()
            r = await client.get(url)
            out.append((time.perf_counter() - t) * 1e3 if r.status_code == 200 else -1.0)
    async def main():
        out = []
        limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
        async with httpx.AsyncClient(limits=limits, timeout=30) as client:
            end = time.monotonic() + seconds
            await asyncio.gather(*(poll(client, out, end) for _ in range(n)))
        print(json.dumps(out))
    asyncio.run(main())
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _trace(controller: Any, seconds: float, load: tuple[str, int] | None) -> tuple[dict, list[float]]:
    """One trace of ``seconds``; with ``load`` = (url, pollers) the pollers run meanwhile."""
    from vitac.runtime.control import TraceParams

    poller = None
    if load is not None:
        poller = subprocess.Popen([sys.executable, "-c", POLLER, load[0], str(load[1]), str(seconds)],
                                  stdout=subprocess.PIPE, text=True)
    controller.start(TraceParams(max_duration_s=seconds))
    summary = controller.wait(seconds + 60)
    latencies: list[float] = []
    if poller is not None:
        out, _ = poller.communicate(timeout=120)
        latencies = json.loads(out)
    if summary is None:
        raise RuntimeError("the benchmark trace did not finish")
    return summary.timing, latencies


def _health_ms(port: int) -> float:
    """Connect, ``GET /v1/health``, read the whole answer, on a new connection: [ms]."""
    t = time.perf_counter()
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(b"GET /v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
        reply = b""
        while chunk := s.recv(65536):
            reply += chunk
    if not reply.startswith(b"HTTP/1.1 200"):
        raise RuntimeError(f"/v1/health answered {reply[:60]!r}")
    return (time.perf_counter() - t) * 1e3


def _idle_flood(port: int, limits: Any, peers: int, samples: int) -> dict[str, Any]:
    """Health latency with ``peers`` idle connections open (opened just before, so within the
    head timeout); the idle peers are closed afterwards."""
    evicted0 = limits.evicted
    idle = [socket.create_connection(("127.0.0.1", port), timeout=10) for _ in range(peers)]
    try:
        time.sleep(0.2)
        lat = [_health_ms(port) for _ in range(samples)]
        open_now = len(limits.idle)
    finally:
        for s in idle:
            s.close()
    deadline = time.monotonic() + 10
    while len(limits.idle) > 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    return summarise(f"health_latency_{peers}_idle_peers", lat, "ms", idle_peers=peers,
                     evicted=limits.evicted - evicted0, idle_connections_held=open_now,
                     under_100ms=sum(x < 100.0 for x in lat) / len(lat))


def _stream_rates(port: int, token: str | None, sse_n: int, mjpeg_n: int, seconds: float) -> dict[str, Any]:
    """MJPEG frames per second per client (and SSE events per client) with ``sse_n`` SSE and
    ``mjpeg_n`` MJPEG clients reading for ``seconds``."""
    from vitac.server.bench_clients import close_all, open_stream, pump

    sse = [open_stream(port, "/v1/events", "sse", source=f"127.0.0.{10 + i // 5}") for i in range(sse_n)]
    mjpeg = [open_stream(port, "/v1/stream/top.mjpg", "mjpeg", token, source=f"127.0.1.{10 + i // 4}")
             for i in range(mjpeg_n)]
    try:
        pump(sse + mjpeg, seconds)
    finally:
        close_all(sse + mjpeg)
    refused = [c.status for c in sse + mjpeg if c.status != 200]
    if refused:
        raise RuntimeError(f"stream clients refused: {refused}")
    return {"fps": [c.frames / seconds for c in mjpeg], "sse_events": [c.frames for c in sse]}


def run(options: BenchOptions) -> BenchReport:
    from vitac.runtime.control import build_sim_controller
    from vitac.runtime.config import build_config
    from vitac.server.config import DaemonConfig
    from vitac.server.main import build_app
    import tempfile

    from vitac.runtime.control import TraceParams
    from vitac.server.connections import ConnectionLimits, ensure_descriptor_budget
    from vitac.server.daemon import SWITCH_INTERVAL_S, serving_in_thread

    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the daemon does
    seconds = 4.0 if options.quick else 12.0
    stream_s = 3.0 if options.quick else 8.0
    samples = 20 if options.quick else 50
    pollers = 100
    token = "bench-token-0123456789abcdef"
    episodes = tempfile.mkdtemp(prefix="vitac-bench-api-")
    controller = build_sim_controller("cable", policy="expert", episodes_dir=episodes, realtime=True,
                                      image_size=128, config={"deadline_fault": False, "record": False})
    port = _free_port()
    config = build_config(DaemonConfig, {"api": {"port": port, "token": token}})
    cap = config.api.max_connections
    ensure_descriptor_budget(2 * (cap + cap // 2))  # both ends of every idle peer live in this process
    app = build_app(controller, config, token)
    limits = ConnectionLimits(cap, config.api.header_timeout_s)
    serving = contextlib.ExitStack()
    serving.enter_context(serving_in_thread(app, config, limits, name="vitac-bench-api", host="127.0.0.1"))
    floods, streams = [], {}
    try:
        quiet, _ = _trace(controller, seconds, None)
        loaded, lat = _trace(controller, seconds, (f"http://127.0.0.1:{port}/v1/status", pollers))
        from pathlib import Path as _Path

        from vitac.runtime.benches.episode_list import make_episodes

        make_episodes(_Path(episodes), 200 if options.quick else 1000)
        import httpx

        httpx.get(f"http://127.0.0.1:{port}/v1/episodes", timeout=600)  # the index is built once, before
        list_loaded, list_lat = _trace(controller, seconds, (f"http://127.0.0.1:{port}/v1/episodes", 4))
        for peers in (0, cap // 4, cap // 2, cap - 8, cap + cap // 2):
            floods.append(_idle_flood(port, limits, peers, samples))
        for name, sse_n, mjpeg_n in (("alone_1", 0, 1), ("alone_20", 0, 20), ("with_50_sse", 50, 20)):
            controller.start(TraceParams(max_duration_s=stream_s + 10))  # events flow during each phase
            streams[name] = _stream_rates(port, token, sse_n, mjpeg_n, stream_s)
            streams[name]["trace_running_throughout"] = controller.status().state.value == "running"
            controller.stop()
            controller.wait(30)
    finally:
        serving.close()
        controller.close()
    ok = [x for x in lat if x >= 0]
    nominal_ms = 4.0
    api = config.api
    report = BenchReport("api", config={"pollers": pollers, "trace_s": seconds, "servo_rate_hz": 250,
                                        "policy": "scripted expert", "image_size": 128,
                                        "max_connections": cap, "header_timeout_s": api.header_timeout_s,
                                        "stream_fps": api.stream_fps, "stream_s": stream_s,
                                        "sse_clients_max": api.sse_clients_max,
                                        "stream_clients_max": api.stream_clients_max})
    report.results.append(summarise("status_latency_100_pollers", ok, "ms", errors=len(lat) - len(ok),
                                    requests_per_s=len(ok) / seconds))
    list_ok = [x for x in list_lat if x >= 0]
    if list_ok:
        report.results.append(summarise("episode_list_latency_4_pollers", list_ok, "ms",
                                        episodes=200 if options.quick else 1000, errors=len(list_lat) - len(list_ok)))
    for name, t in (("no_load", quiet), ("100_pollers", loaded), ("4_episode_list_pollers", list_loaded)):
        if "servo_period_p99_ms" in t:
            report.results.append(figure(f"servo_period_p99_deviation_{name}", t["servo_period_p99_ms"] - nominal_ms,
                                         "ms", p50_ms=t.get("servo_period_p50_ms"),
                                         missed_deadlines=t.get("missed_deadlines"),
                                         max_gap_ms=t.get("max_servo_gap_ms")))
    report.results.extend(floods)
    alone = float(np.median(streams["alone_20"]["fps"]))
    for name, doc in streams.items():
        extra = {"clients": len(doc["fps"]), "sse_clients": len(doc["sse_events"]),
                 "trace_running_throughout": doc["trace_running_throughout"]}
        if doc["sse_events"]:
            extra["sse_events_per_client_median"] = float(np.median(doc["sse_events"]))
        report.results.append(summarise(f"mjpeg_fps_per_client_{name}", doc["fps"], "Hz", **extra))
    report.results.append(figure("mjpeg_fps_with_50_sse_vs_alone", float(np.median(streams["with_50_sse"]["fps"]))
                                 / alone, "x", min_ratio=min(streams["with_50_sse"]["fps"]) / alone))
    return report
