"""``vitac bench remote``: what serving the policy over a websocket costs, and that it changes nothing.

Two parts (docs/remote-policy.md has the figures):

1. **Round trip over loopback** at 96² (the bundled sim policy) and 480² (the paper's input
   size; a random-weight paper-size model, :func:`vitac.bench_models.cached_random_model`):
   ``predict`` of the local :class:`~vitac.runtime.policy.OnnxPolicy` beside
   :class:`~vitac.runtime.remote.RemotePolicy` through ``vitac policy-server`` in its own
   process with raw and JPEG images, on one simulator frame pair of that size. The calls
   are interleaved (local, raw, jpeg, local, ...) so a shared machine's load falls on all
   three alike. Figures: median / p90 wall time per call [ms], the overhead ``remote -
   local`` of the medians [ms], the server's own inference time, and the request size [kB].
2. **Closed loop**: the bundled policy through the server vs local on the same seeds
   (simulated clock, the evaluation's fixed 30 ms modelled latency), per-trial outcomes
   compared; success counts of both and the number of trials whose outcome differs.

Both sides run onnxruntime with one intra-op thread (two processes with a spinning thread
pool each would fight over a 2-core machine's cores and time that, not the network). Tests
never assert on these figures.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise

__all__ = ["run", "ServerProcess", "round_trip_figures", "closed_loop_figures"]

_TOKEN = "bench-token-" + "0" * 20


class ServerProcess:
    """``vitac policy-server --model MODEL --port 0`` in a child process (a context manager).

    Attributes:
        url: the server's address once started.
    """

    def __init__(self, model: str | Path, threads: int = 0, token: str = _TOKEN):
        self.model, self.threads, self.token = str(model), int(threads), token
        self.url = ""
        self._proc: subprocess.Popen | None = None
        self._dir = tempfile.TemporaryDirectory(prefix="vitac-bench-remote-")

    def __enter__(self) -> "ServerProcess":
        token_file = Path(self._dir.name) / "token"
        token_file.write_text(self.token)
        token_file.chmod(0o600)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "vitac", "policy-server", "--model", self.model, "--port", "0", "--providers",
             "cpu", "--threads", str(self.threads), "--token-file", str(token_file)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self._proc.stdout.readline()
        if "listening on" not in line:
            err = self._proc.stderr.read()[-1500:]
            self.__exit__()
            raise RuntimeError(f"policy server did not start: {line!r} {err}")
        self.url = line.split("listening on", 1)[1].strip()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._dir.cleanup()


def _frames(size: int) -> tuple[np.ndarray, np.ndarray]:
    """One simulator (top, tactile) frame pair rendered at ``size``² (realistic JPEG content)."""
    from vitac.runtime.control import build_sim_controller

    c = build_sim_controller("cable", image_size=size, tactile_size=size, realtime=False)
    try:
        c.plant.begin(0)
        frames = c.plant.read_frames()
        return frames["top"].image.copy(), frames["tactile"].image.copy()
    finally:
        c.close()


def round_trip_figures(model: str | Path, label: str, repeats: int, threads: int = 1,
                       jpeg_quality: int = 90) -> list[dict[str, Any]]:
    """Local vs remote (raw, jpeg) ``predict`` on ``model``; figures named ``<label> ...``."""
    import time

    from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
    from vitac.runtime.remote import RemotePolicy
    from vitac.runtime.remote.image_codec import encode_image
    from vitac.runtime.remote.msgpack_numpy import packb

    local = OnnxPolicy.load(model, OnnxPolicyConfig(providers=["cpu"], intra_op_threads=threads))
    h, w, _ = local.image_shapes["top"]
    top, tactile = _frames(max(h, w))
    images = {}
    for cam, img in (("top", top), ("tactile", tactile)):
        pre = local.preprocessing[cam]
        frame = pre.apply(img)
        images[cam] = pre.network_image(frame, frame)  # a start-frame model: the frame is its own start
    top, tactile = images["top"], images["tactile"]
    state = np.asarray(local.model_metadata.normalisation.state_mean, np.float32)
    out: list[dict[str, Any]] = []
    with ServerProcess(model, threads) as server:
        remotes = {codec: RemotePolicy.connect({"url": server.url, "token": _TOKEN, "image_codec": codec,
                                                "jpeg_quality": jpeg_quality, "request_timeout_s": 60.0})
                   for codec in ("raw", "jpeg")}
        calls = {"local": lambda: local.predict(state, top, tactile),
                 **{f"remote {c}": (lambda r=r: r.predict(state, top, tactile)) for c, r in remotes.items()}}
        samples: dict[str, list[float]] = {k: [] for k in calls}
        server_ms: dict[str, list[float]] = {c: [] for c in remotes}
        for i in range(repeats + 2):  # two untimed rounds first
            for name, fn in calls.items():
                t0 = time.perf_counter()
                fn()
                dt = (time.perf_counter() - t0) * 1e3
                if i >= 2:
                    samples[name].append(dt)
                    codec = name.removeprefix("remote ")
                    if codec in remotes:
                        server_ms[codec].append(remotes[codec].last_server_infer_ms)
        for r in remotes.values():
            r.close()
    loc = float(np.median(samples["local"]))
    out.append(summarise(f"{label} local predict", samples["local"], "ms"))
    for codec in remotes:
        name = f"remote {codec}"
        size = len(packb({"type": "infer", "id": 1, "state": state,
                          "top": encode_image(top, codec, jpeg_quality),
                          "tactile": encode_image(tactile, codec, jpeg_quality)}))
        out.append(summarise(f"{label} {name} predict", samples[name], "ms", request_kB=round(size / 1e3, 1),
                             server_infer_ms_median=float(np.median(server_ms[codec]))))
        out.append(figure(f"{label} {name} overhead", float(np.median(samples[name])) - loc, "ms",
                          note="median remote - median local (loopback, server in its own process)"))
        wire = np.asarray(samples[name]) - np.asarray(server_ms[codec])
        out.append(summarise(f"{label} {name} round trip - server inference", wire.tolist(), "ms",
                             note="per call: encode, msgpack, loopback, decode, scheduling"))
    return out


def closed_loop_figures(model: str | Path, objects: list[str], trials: int, threads: int = 1) -> list[dict[str, Any]]:
    """Success of ``model`` local vs through the server on the same seeds."""
    from vitac.runtime.evaluation.config import EvalConfig
    from vitac.runtime.evaluation.run import run_evaluation

    common = {"objects": objects, "trials": trials, "threads": threads}
    local = run_evaluation(EvalConfig(**common, model=model), progress=False).trials
    with ServerProcess(model, threads) as server:
        before = os.environ.get("VITAC_POLICY_TOKEN")
        os.environ["VITAC_POLICY_TOKEN"] = _TOKEN
        try:
            remote = run_evaluation(EvalConfig(**common, model=server.url), progress=False).trials
        finally:
            if before is None:
                os.environ.pop("VITAC_POLICY_TOKEN", None)
            else:
                os.environ["VITAC_POLICY_TOKEN"] = before
    n = len(local)
    differ = sum(a["outcome"] != b["outcome"] or a["steps"] != b["steps"] for a, b in zip(local, remote))
    return [figure("closed loop local success", sum(t["outcome"] == "success" for t in local), "trials", n=n,
                   objects=",".join(objects)),
            figure("closed loop remote success", sum(t["outcome"] == "success" for t in remote), "trials", n=n,
                   objects=",".join(objects)),
            figure("closed loop trials differing", differ, "trials", n=n, note="outcome or step count")]


def run(options: BenchOptions, model_480: str | Path | None = None) -> BenchReport:
    """The bench. ``options.model``: the 96² model (default the bundled sim policy); ``model_480``
    the 480² one (:mod:`vitac.bench_remote` passes a random-weight paper-size model; None skips it)."""
    from vitac.runtime.evaluation.config import default_model_path

    model96 = options.model or str(default_model_path())
    model480 = None if model_480 is None else str(model_480)
    objects = ["cable", "towel"] if options.quick else ["cable", "shoelace", "towel"]
    trials = options.n(10, 3)
    report = BenchReport("remote", config={"model_96": model96, "model_480": model480, "objects": objects,
                                           "trials_per_object": trials, "transport": "loopback websocket",
                                           "jpeg_quality": 90})
    report.results += round_trip_figures(model96, "96px", options.n(50, 10))
    if model480:
        report.results += round_trip_figures(model480, "480px", options.n(10, 3))
    else:
        report.results.append(figure("480px round trip", float("nan"), "ms", error="no 480 px model given"))
    report.results += closed_loop_figures(model96, objects, trials)
    return report
