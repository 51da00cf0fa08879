"""``vitac bench api``: /v1/status latency under 100 concurrent pollers during a simulated
trace, and the servo loop's period with and without that load.

The daemon (uvicorn + the real-time simulated controller, scripted-expert policy) runs in
this process, as on the robot; the pollers run in a separate process (they are clients),
each looping ``GET /v1/status`` on a keep-alive connection for the trace's duration.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import textwrap
import threading
import time
from typing import Any

import uvicorn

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


def run(options: BenchOptions) -> BenchReport:
    from vitac.runtime.control import build_sim_controller
    from vitac.runtime.config import build_config
    from vitac.server.config import DaemonConfig
    from vitac.server.main import build_app
    import tempfile

    from vitac.server.daemon import SWITCH_INTERVAL_S

    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the daemon does
    seconds = 4.0 if options.quick else 12.0
    pollers = 100
    episodes = tempfile.mkdtemp(prefix="vitac-bench-api-")
    controller = build_sim_controller("cable", policy="expert", episodes_dir=episodes, realtime=True,
                                      image_size=128, config={"deadline_fault": False, "record": False})
    port = _free_port()
    config = build_config(DaemonConfig, {"api": {"port": port}})
    app = build_app(controller, config, None)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.01)
    try:
        quiet, _ = _trace(controller, seconds, None)
        loaded, lat = _trace(controller, seconds, (f"http://127.0.0.1:{port}/v1/status", pollers))
    finally:
        app.state.shutting_down.set()
        server.should_exit = True
        thread.join(10)
        controller.close()
    ok = [x for x in lat if x >= 0]
    nominal_ms = 4.0
    report = BenchReport("api", config={"pollers": pollers, "trace_s": seconds, "servo_rate_hz": 250,
                                        "policy": "scripted expert", "image_size": 128})
    report.results.append(summarise("status_latency_100_pollers", ok, "ms", errors=len(lat) - len(ok),
                                    requests_per_s=len(ok) / seconds))
    for name, t in (("no_load", quiet), ("100_pollers", loaded)):
        if "servo_period_p99_ms" in t:
            report.results.append(figure(f"servo_period_p99_deviation_{name}", t["servo_period_p99_ms"] - nominal_ms,
                                         "ms", p50_ms=t.get("servo_period_p50_ms"),
                                         missed_deadlines=t.get("missed_deadlines"),
                                         max_gap_ms=t.get("max_servo_gap_ms")))
    return report
