"""``vitac bench control [--json] [--model M] [--config paper|small] [--quick]``: the real-time loop's timing.

What runs: the tracing controller in real-time mode on the embedded simulator (servo thread
at 250 Hz on ``perf_counter`` deadlines, step thread at the model's 30 Hz, inference on its
own thread), for 30 s (5 s with ``--quick``) per mode, with an ONNX model running
onnxruntime on one intra-op thread (the "other core"). The model is ``--model``; without
it the bench dispatcher (:func:`vitac.bench_models.cached_random_model`) hands this bench the
``paper``-size model with random weights (``--config small`` for the small one), exported
once by the export part (needs the ``[train]`` extra) and cached in ``~/.cache/vitac/bench/``:
runtime/ neither imports nor starts training or export code.

The timing, not the model's behaviour, is what is measured: every inference is the real
ONNX run on the real preprocessed frames, but the actions executed are a slow scripted sway
of the sliding gripper (hold + 1 cm sinusoid), so a random-weight model cannot end the 30 s
with a safety stop; deadline faults are off (the misses are counted, not acted on).

Figures, per mode: ``async_process`` (the servo loop in its own process,
:mod:`vitac.runtime.control.servo_process`: the robot's setting), ``async_thread`` (the
servo loop as a thread of the controller's process), and ``sync`` (what a synchronous ACT
client does: the loop stalls for one inference at every chunk boundary):

- ``*_servo_period``: time between successive commands [ms] (p50, p99, max);
- ``*_servo_period_deviation``: ``|period - 4 ms|`` [ms] (target p99 <= 1 ms for async_process);
- ``*_max_gap`` and ``*_gaps_over_1.5_periods`` (count; target 0 for async_process);
- ``*_e2e_latency``: frame capture to the first servo command that used its chunk [ms], on the
  wall clock;
- ``*_inference``: onnxruntime time per chunk [ms].

Motion safety, measured on the commands sent (lockstep simulator, no model, ~1 s each):

- ``streamed_tcp_speed_max_<request>_<arm>``: the fastest TCP of the commands actually sent to
  the robot (finite differences of FK of consecutive servo commands) while a drifting
  policy asks 0.3 m/s or 2 m/s of the right TCP [m/s]; target <= ``max_tcp_speed_mps``
  (0.4), every tick, both TCPs (:mod:`vitac.runtime.control.stream_guard`);
  ``stream_guard_scaled_ticks_<request>``: the ticks whose step the guard shortened;
- ``stream_guard_cost_per_tick``: the per-tick guard (joint range + TCP speed) [us];
- ``collision_check_per_solve``: the capsule collision check of one configuration, as the
  controller runs it on every IK solution [us], on the 2 m/s run's streamed commands, and
  ``streamed_min_clearance`` over them [mm] with its pair.

Baseline ``platform_floor_*``: the same figures for a bare 250 Hz ``SCHED_FIFO`` sleep loop
in a fresh interpreter that does nothing else: what the OS (or VM) delivers at all. On a
cloud VM it misses by milliseconds now and then (the hypervisor), so ``async_process`` can
reach the floor but not zero; on a PREEMPT_RT kernel the floor is tens of microseconds.

Figures measured on a loaded machine are not comparable with a quiet one: the report
carries ``os.getloadavg()`` at the start and the end.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise
from vitac.runtime.errors import ModelError
from vitac.runtime.policy_base import Policy, PolicyOutput

__all__ = ["run", "SwayPolicy", "DriftPolicy", "streamed_tcp_speed", "stream_guard_cost_us", "collision_check_cost"]




def _log(text: str) -> None:
    print(f"[bench control] {text}", file=sys.stderr, flush=True)


class SwayPolicy(Policy):
    """Runs a real policy for its cost; returns a slow sway of the sliding TCP as the chunk.

    Args:
        inner: the policy whose ``predict`` is timed (its output is discarded after a finiteness check).
        amplitude: sway amplitude along world y [m].
        period_s: sway period [s].
    """

    def __init__(self, inner: Policy, amplitude: float = 0.01, period_s: float = 4.0):
        self.inner = inner
        self.state_space, self.chunk_size, self.fps = "cartesian", inner.chunk_size, inner.fps
        self.preprocessing = getattr(inner, "preprocessing", {})
        self.metadata = getattr(inner, "metadata", None)
        self.amplitude, self.period_s = amplitude, period_s
        self._origin: np.ndarray | None = None
        self.calls = 0

    def reset(self) -> None:
        self._origin = None
        self.calls = 0

    def predict(self, state, top, tactile) -> PolicyOutput:
        out = self.inner.predict(state, top, tactile)
        if not (np.all(np.isfinite(out.actions)) and np.all(np.isfinite(out.completion))):
            raise ModelError("the benchmarked model produced non-finite outputs")
        state = np.asarray(state, float)
        if self._origin is None:
            self._origin = state.copy()
        k = self.chunk_size
        steps = self.calls_to_step(state)
        t = (steps + np.arange(k)) / self.fps
        a = np.repeat(self._origin[None], k, axis=0)
        a[:, 8] += self.amplitude * np.sin(2 * np.pi * t / self.period_s)
        self.calls += 1
        return PolicyOutput(a, np.zeros(k))

    def calls_to_step(self, state: np.ndarray) -> float:
        """The policy step of this observation (from the wall clock since the first call)."""
        now = time.perf_counter()
        if self.calls == 0:
            self._t0 = now
        return (now - self._t0) * self.fps


#: The platform's floor: a bare SCHED_FIFO sleep loop at 250 Hz in a fresh interpreter, pinned
#: like the servo process, doing nothing else (prints one JSON line: the periods' figures).
_FLOOR_CODE = r"""
import gc, json, os, sys, time
seconds, cpu = float(sys.argv[1]), int(sys.argv[2])
gc.disable()
fifo = True
try:
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
except (OSError, AttributeError):
    fifo = False
periods, last, nxt = [], None, time.perf_counter()
end = nxt + seconds
while nxt < end:
    nxt += 0.004
    d = nxt - time.perf_counter()
    if d > 0:
        time.sleep(d)
    now = time.perf_counter()
    if last is not None:
        periods.append(now - last)
    last = now
print(json.dumps({"periods_ms": [p * 1e3 for p in periods], "sched_fifo": fifo}))
"""


def platform_floor(seconds: float, cpu: int = 0) -> dict:
    """Periods [ms] of a bare 250 Hz SCHED_FIFO sleep loop (no Ruckig, no parent): what the
    OS/VM can deliver at all; a servo loop cannot be more regular than this."""
    import json

    proc = subprocess.run([sys.executable, "-c", _FLOOR_CODE, str(seconds), str(cpu)], capture_output=True,
                          text=True, timeout=seconds + 60)
    if proc.returncode != 0:
        raise ModelError(f"platform floor loop failed: {proc.stderr[-400:]}")
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"periods_ms": np.asarray(doc["periods_ms"], float), "sched_fifo": doc["sched_fifo"]}


#: bench mode -> controller settings
MODES: dict[str, dict] = {
    "async_process": {"inference_mode": "async", "servo_process": True},
    "async_thread": {"inference_mode": "async", "servo_process": False},
    "sync": {"inference_mode": "sync"},
}


def _mode(model_policy: Policy, mode: str, seconds: float, tmp: Path) -> dict:
    from vitac.runtime.control import TraceParams, build_sim_controller

    cfg = {**MODES[mode], "deadline_fault": False, "contact_lost_frames": 10 ** 6,
           "max_duration_s": seconds, "manipulability_floor_ratio": 0.0, "record": True}
    cores = os.cpu_count() or 1
    if cores >= 2:  # the loop on core 0, the model on the last core
        cfg.update(servo_cpus=[0], inference_cpus=[cores - 1])
    c = build_sim_controller("cable", model=SwayPolicy(model_policy), episodes_dir=tmp / mode, realtime=True,
                             config=cfg)
    try:
        _log(f"{mode}: running {seconds:g} s in real time")
        summary = c.run_episode(TraceParams(max_duration_s=seconds), timeout=seconds + 600)
        run = c._run
        return {"periods_ms": np.asarray(run.deadlines.periods, float) * 1e3,
                "e2e_ms": np.asarray(run.latency.wall_samples_s, float) * 1e3,
                "inference_ms": np.asarray(run.source.compute_samples, float) * 1e3,
                "summary": summary}
    finally:
        c.close()


class DriftPolicy(Policy):
    """Cartesian policy asking the right TCP to drift at ``speed`` [m/s] along -y (state as the chunk's base)."""

    state_space, chunk_size, fps = "cartesian", 20, 30.0

    def __init__(self, speed: float):
        self.speed = float(speed)

    def predict(self, state, top, tactile) -> PolicyOutput:
        a = np.repeat(np.asarray(state, float)[None], self.chunk_size, axis=0)
        a[:, 8] -= self.speed * (np.arange(self.chunk_size) + 1) / self.fps
        return PolicyOutput(a, np.zeros(self.chunk_size))


def streamed_tcp_speed(request_mps: float, seconds: float = 1.0) -> dict:
    """Max TCP speed of every command sent to the (simulated) robot for a ``request_mps`` [m/s] drift,
    per arm [m/s], and the stream guard's counts (lockstep, so the figure is the same on any machine)."""
    from vitac.runtime.control import TraceParams, build_sim_controller
    from vitac.runtime.robots.command_log import CommandLog

    with tempfile.TemporaryDirectory(prefix="vitac-bench-speed-") as tmp:
        c = build_sim_controller("cable", model=DriftPolicy(request_mps), episodes_dir=tmp, realtime=False,
                                 image_size=64, config={"contact_lost_frames": 10 ** 6, "record": False})
        env = c.plant.env
        log = CommandLog(env.robot)
        c.plant.begin = lambda seed, label=None: (env.reset(seed), setattr(c.plant, "robot", log))
        try:
            summary = c.run_episode(TraceParams(max_duration_s=seconds), timeout=120)
            poses = np.array([c.kin.ee_pose(q) for q in log.sent])
        finally:
            c.close()
    speed = {arm: float((np.linalg.norm(np.diff(poses[:, 7 * i:7 * i + 3], axis=0), axis=1) / 0.004).max())
             for i, arm in enumerate(("left", "right"))}
    return {"speed": speed, "ticks": len(log.sent), "guard": summary.timing.get("stream_guard", {}),
            "sent": log.sent}


def collision_check_cost(sent: list[np.ndarray]) -> tuple[np.ndarray, float, tuple[str, str]]:
    """The capsule collision check (:mod:`vitac.runtime.kinematics.collision`) on streamed commands:
    its cost per configuration [us] (the controller runs it once per IK solution) and the
    smallest clearance over them [m] with its pair."""
    from vitac.runtime.kinematics import YumiKinematics
    from vitac.runtime.kinematics.collision import CollisionModel

    model = CollisionModel(YumiKinematics())
    for q in sent[:3]:  # warm-up
        model.check(q)
    cost, clearance, pair = [], np.inf, ("", "")
    for q in sent:
        t0 = time.perf_counter()
        report = model.check(q)
        cost.append((time.perf_counter() - t0) * 1e6)
        if report.distance_m < clearance:
            clearance, pair = report.distance_m, report.pair
    return np.asarray(cost), float(clearance), pair


def stream_guard_cost_us(ticks: int = 2000) -> np.ndarray:
    """Per-tick cost of the stream's guards [us]: a guarded and an unguarded streamer on the same motion."""
    from vitac.runtime.control import ControllerConfig
    from vitac.runtime.control.streaming import JointStreamer, streamer_limits
    from vitac.runtime.kinematics import YumiKinematics

    kin = YumiKinematics()
    limits = streamer_limits(kin, ControllerConfig())
    costs = []
    for guard in (limits["tcp_guard"], None):
        s = JointStreamer(**{**limits, "tcp_guard": guard})
        q = kin.ready_posture()
        s.reset(q)
        times = np.empty(ticks)
        for k in range(ticks):
            if k % 8 == 0:
                q = q.copy()
                q[7:11] += 0.02 * np.sin(k / 80.0)  # a fast joint sway: the guard scales often
                s.set_target(q, np.zeros(14), arrival_s=1 / 30)
            t = time.perf_counter()
            s.update()
            times[k] = time.perf_counter() - t
        costs.append(times)
    return (costs[0] - np.median(costs[1])) * 1e6


def run(options: BenchOptions) -> BenchReport:
    """Run the bench (module docstring)."""
    from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig

    config = options.config or "paper"
    if not options.model:
        raise ModelError("the control bench times a model: pass --model FILE (`vitac bench control` builds a "
                         "random-weight one itself when the [train] extra is installed)")
    model = Path(options.model)
    seconds = 5.0 if options.quick else 30.0
    if options.repeats:
        seconds = float(options.repeats)
    policy = OnnxPolicy.load(model, OnnxPolicyConfig(providers=["cpu"], intra_op_threads=1, warmup_runs=2))
    load0 = os.getloadavg()
    report = BenchReport("control", config={
        "model": str(model), "model_config": config if options.random_model else "given", "seconds_per_mode": seconds,
        "servo_rate_hz": 250.0, "policy_rate_hz": policy.fps, "chunk_size": policy.chunk_size,
        "onnx_intra_op_threads": 1, "pinning": "servo loop (process or thread) on CPU 0, inference on the last CPU (Linux); SCHED_FIFO 50 for the servo process where permitted",
        "loadavg_start": [round(x, 2) for x in load0],
        "actions": "scripted sway (timing bench: the model's outputs are computed and discarded)"})
    _log(f"platform floor: a bare SCHED_FIFO sleep loop for {seconds:g} s")
    floor = platform_floor(seconds)
    with tempfile.TemporaryDirectory(prefix="vitac-bench-control-") as tmp:
        results = {mode: _mode(policy, mode, seconds, Path(tmp)) for mode in MODES}
    report.config["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    period = 4.0
    for mode, r in results.items():
        p = r["periods_ms"]
        report.results.append(summarise(f"{mode}_servo_period", p, "ms"))
        report.results.append(summarise(f"{mode}_servo_period_deviation", np.abs(p - period), "ms"))
        report.results.append(figure(f"{mode}_max_gap", float(p.max()), "ms"))
        report.results.append(figure(f"{mode}_gaps_over_1.5_periods", int((p > 1.5 * period).sum()), "count",
                                     of=int(p.size)))
        if r["e2e_ms"].size:
            report.results.append(summarise(f"{mode}_e2e_latency", r["e2e_ms"], "ms"))
        if r["inference_ms"].size:
            report.results.append(summarise(f"{mode}_inference", r["inference_ms"], "ms"))
        s = r["summary"]
        report.results.append(figure(f"{mode}_starved_steps", s.timing.get("starved_steps", 0), "count"))
    fp = floor["periods_ms"]
    report.config["platform_floor_sched_fifo"] = floor["sched_fifo"]
    report.baselines.append(figure("platform_floor_gaps_over_1.5_periods", int((fp > 1.5 * period).sum()), "count",
                                   of=int(fp.size), source="bare SCHED_FIFO sleep loop, same machine, same run"))
    report.baselines.append(summarise("platform_floor_period_deviation", np.abs(fp - period), "ms"))
    report.baselines.append(figure("platform_floor_max_gap", float(fp.max()), "ms"))
    cap = 0.4
    for request in (0.3, 2.0):
        _log(f"streamed TCP speed: a {request:g} m/s request, lockstep")
        r = streamed_tcp_speed(request)
        for arm, v in r["speed"].items():
            report.results.append(figure(f"streamed_tcp_speed_max_{request:g}mps_request_{arm}", v, "m/s",
                                         target=f"<= {cap} (max_tcp_speed_mps), every tick", of=r["ticks"]))
        report.results.append(figure(f"stream_guard_scaled_ticks_{request:g}mps_request",
                                     r["guard"].get("speed_scaled_ticks", 0), "count", of=r["ticks"]))
        if request == 2.0:
            cost, clearance, pair = collision_check_cost(r["sent"])
            report.results.append(summarise("collision_check_per_solve", cost, "us",
                                            note="capsule check of one configuration (run once per IK solution)"))
            report.results.append(figure("streamed_min_clearance", clearance * 1e3, "mm", pair=list(pair),
                                         of=len(r["sent"])))
    report.results.append(summarise("stream_guard_cost_per_tick", stream_guard_cost_us(), "us"))
    a, s_ = results["async_process"]["periods_ms"], results["sync"]["periods_ms"]
    report.baselines.append(figure("sync_max_gap", float(s_.max()), "ms", source="measured in this run"))
    report.baselines.append(figure("async_thread_max_gap", float(results["async_thread"]["periods_ms"].max()), "ms",
                                   source="measured in this run"))
    report.results.append(figure("sync_over_async_max_gap", float(s_.max()) / max(float(a.max()), 1e-9), "x"))
    return report
