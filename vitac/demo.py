"""``make demo``: the daemon on the simulator, one trace over HTTP, progress, outcome, summary.

Runs in the runtime-only install (no torch): starts ``vitac serve --sim`` as a child process
on a free loopback port with a fresh token, starts a trace through the REST API, prints the
predicted completion and the tactile contact offset as the trace runs, then the outcome, the
episode file, a contact sheet of the episode and the dashboard address, stops the daemon
with SIGTERM (controlled stop) and exits 0. ``--keep-serving`` leaves the daemon running so
the dashboard can be opened.
"""
from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Api:
    """A tiny stdlib client of the daemon's REST API."""

    def __init__(self, base: str, token: str):
        self.base, self.token = base, token

    def call(self, method: str, path: str, body: dict | None = None, timeout: float = 10.0) -> tuple[int, Any]:
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers={"Authorization": f"Bearer {self.token}",
                                              "Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")


def _bar(fraction: float, width: int = 30) -> str:
    n = int(round(max(0.0, min(1.0, fraction)) * width))
    return "#" * n + "-" * (width - n)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vitac.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="cable", help="simulator object preset")
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="episodes and summary go here")
    ap.add_argument("--model", type=Path, default=None, help="ONNX policy (default: the bundled one)")
    ap.add_argument("--policy", choices=["onnx", "expert"], default=None,
                    help="default: the bundled ONNX policy when shipped, else the scripted expert")
    ap.add_argument("--max-duration", type=float, default=40.0, help="trace time limit [s]")
    ap.add_argument("--keep-serving", action="store_true", help="leave the daemon running at the end")
    args = ap.parse_args(argv)

    from vitac.runtime.assets import ASSETS_DIR

    bundled = ASSETS_DIR / "sim_policy.onnx"
    policy = args.policy or ("onnx" if (args.model or bundled.exists()) else "expert")
    episodes = (args.out / "episodes").resolve()
    episodes.mkdir(parents=True, exist_ok=True)
    port, token = _free_port(), secrets.token_urlsafe(24)
    cmd = [sys.executable, "-m", "vitac", "serve", "--sim", "--port", str(port), "--object", args.object,
           "--episodes-dir", str(episodes), "--policy", policy]
    if args.model:
        cmd += ["--model", str(args.model)]
    env = dict(os.environ, VITAC_API_TOKEN=token)
    log_path = args.out / "daemon.log"
    print(f"[demo] starting the daemon: {' '.join(cmd[2:])}  (log: {log_path})", flush=True)
    log = open(log_path, "w")
    daemon = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    api = Api(f"http://127.0.0.1:{port}", token)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                code, health = api.call("GET", "/v1/health", timeout=1)
                if code == 200:
                    break
            except (urllib.error.URLError, ConnectionError, OSError):
                pass
            if daemon.poll() is not None or time.monotonic() > deadline:
                print(f"[demo] the daemon did not come up; see {log_path}", file=sys.stderr)
                print(log_path.read_text()[-3000:], file=sys.stderr)
                return 1
            time.sleep(0.2)
        code, model = api.call("GET", "/v1/model")
        if code == 200:
            cams = ", ".join(f"{n} {c.get('width')}x{c.get('height')}" for n, c in model.get("cameras", {}).items())
            about = (f"model: {model.get('state_space')} space, chunk {model.get('chunk_size')} at "
                     f"{model.get('fps')} Hz, cameras {cams}, data {str(model.get('dataset_fingerprint'))[:19]}")
        else:
            about = "scripted expert (no model)"
        print(f"[demo] daemon up at {api.base} (vitac {health['version']}); policy: {about}")
        code, started = api.call("POST", "/v1/tracing/start",
                                 {"object_label": args.object, "max_duration_s": args.max_duration})
        if code != 202:
            print(f"[demo] start refused: {code} {started}", file=sys.stderr)
            return 1
        print(f"[demo] tracing {args.object!r}: episode {started['episode_id']}")
        status: dict = {}
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.max_duration + 30:
            _, status = api.call("GET", "/v1/status")
            c = status.get("contact") or {}
            offset = c.get("offset_px")
            completion = status.get("completion") or 0.0
            line = (f"\r  t={status.get('time_s') or 0:5.1f}s  completion [{_bar(completion)}] {completion:4.2f}  "
                    f"contact offset {offset if offset is None else f'{offset:+6.1f}'} px  state {status['state']:<9}")
            print(line, end="", flush=True)
            if status["state"] not in ("running", "stopping"):
                break
            time.sleep(0.25)
        print()
        episode_id = started["episode_id"]
        deadline = time.monotonic() + 20
        ep: dict = {}
        while time.monotonic() < deadline:
            code, ep = api.call("GET", f"/v1/episodes/{episode_id}")
            if code == 200:
                break
            time.sleep(0.2)
        outcome = (ep.get("outcome") or {}) if isinstance(ep, dict) else {}
        print(f"[demo] final state: {status.get('state')}; outcome: {outcome.get('outcome', 'unknown')}"
              f" (completion ratio {outcome.get('completion_ratio', float('nan')):.2f})")
        if status.get("fault"):
            print(f"[demo] fault: {status['fault']}")
        if ep.get("file"):
            sheet = args.out / f"{episode_id}.png"
            subprocess.run([sys.executable, "-m", "vitac", "episode", "show", ep["file"], "--out", str(sheet)],
                           check=False)
            print(f"[demo] episode file: {ep['file']}")
            print(f"[demo] contact sheet: {sheet}")
        print(f"[demo] dashboard: {api.base}/  (token in VITAC_API_TOKEN of the daemon; "
              f"{'still serving, Ctrl-C to stop' if args.keep_serving else 'daemon stops now; rerun with --keep-serving to browse'})")
        if args.keep_serving:
            print(f"[demo] token: {token}")
            daemon.wait()
        return 0
    finally:
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(30)
            except subprocess.TimeoutExpired:
                daemon.kill()
        log.close()


if __name__ == "__main__":
    sys.exit(main())
