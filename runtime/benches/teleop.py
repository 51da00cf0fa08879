"""``vitac bench teleop``: the teleoperation path's latencies and the recording's frame-rate stability.

Runs on the embedded simulator in real time (servo thread at 250 Hz, the 30 Hz step thread),
the simulated operator on the leader side (paper section IV-A's setting: 30 Hz recording),
haptics through the real serial protocol to the fake microcontroller on a pseudo-terminal:

- ``leader_to_target``: leader read -> the follower's joint target handed to the servo stream
  [ms] (forward kinematics, speed clamp, IK, collision check); the first servo command that
  carries it follows within one servo period (4 ms), reported as ``leader_to_command_bound``;
- ``manipulability_to_vibration``: the first observation whose measured manipulability is
  below 0.2 w_max -> the fake microcontroller switching the motor on [ms] (the measured state
  is sampled at the policy rate: add up to one period, 33 ms, for the crossing itself);
- ``dynamixel_read_*``: one read of the replica (a sync read of position and velocity per bus)
  through the real ``dynamixel-sdk`` against the fake Protocol 2.0 bus emulating the wire time,
  both arms on two buses at 1 Mbit/s (the default) and all 16 servos on one bus at 57600 [ms];
- ``recording_frame_interval``: frame-to-frame intervals of a recorded episode [ms] (p50 /
  p99 / max), with ``recording_rate`` [Hz] and ``recording_dropped_frames`` over
  ``--quick`` 10 s / 60 s;
- ``display_latency``: frame capture -> its MJPEG part arriving at a client of the daemon
  [ms]: added by :mod:`vitac.bench_teleop` (the server side; ``runtime`` may not import it).

Baseline: the paper's 30 Hz (33.3 ms frame interval, the leader state sampled once per frame).
"""
from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise

__all__ = ["run"]


class _TimedLeader:
    """Wraps a leader: the perf_counter instant of every read, by the sim time it read at."""

    def __init__(self, inner):
        self.inner, self.reads = inner, []
        self.name, self.kind, self.port = inner.name, inner.kind, inner.port

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def read(self):
        state = self.inner.read()
        self.reads.append(time.perf_counter())
        return state


def _controller(out: Path, realtime: bool = True):
    from vitac.runtime.control import build_sim_controller

    return build_sim_controller("cable", episodes_dir=out, realtime=realtime, image_size=96,
                                config={"deadline_fault": False, "contact_lost_frames": 100_000,
                                        "manipulability_floor_ratio": 0.01})


def _latencies(duration_s: float) -> dict:
    """One real-time run of the singularity drill with serial haptics: leader->target and alert->motor."""
    from vitac.runtime.control import TraceParams
    from vitac.runtime.control.subscribers import RunSubscriber
    from vitac.runtime.teleop.fake_haptics_mcu import FakeHapticsMcu
    from vitac.runtime.teleop.haptic_alerts import HapticAlerts
    from vitac.runtime.teleop.leader_source import LeaderSource
    from vitac.runtime.teleop.serial_haptics import SerialHaptics, SerialHapticsConfig
    from vitac.runtime.teleop.sim_leader import SimLeader

    targets: list[float] = []

    class _Targets(RunSubscriber):
        def on_step(self, record) -> None:
            if record.target is not None:
                targets.append(time.perf_counter())

    with tempfile.TemporaryDirectory() as tmp, FakeHapticsMcu() as mcu:
        c = _controller(Path(tmp))
        try:
            q0 = c.plant.robot.read_state().joint_positions.copy()
            q_sing = q0.copy()
            q_sing[7], q_sing[10], q_sing[12] = q_sing[7] - 0.8, 1.34, 0.6
            leader = _TimedLeader(SimLeader(c.plant, tremor_rad=0.0,
                                            drill=lambda t: q0 + min(t / (0.8 * duration_s), 1.0) * (q_sing - q0)))
            leader.connect()
            device = SerialHaptics(SerialHapticsConfig(port=mcu.path))
            device.connect()
            alerts = HapticAlerts()
            crossings: list[float] = []
            update = alerts.update

            def timed_update(now, ratio, contact, expected=True):
                if ratio["right"] < alerts.config.manipulability_lambda_w and not crossings:
                    crossings.append(time.perf_counter())
                return update(now, ratio, contact, expected)

            alerts.update = timed_update
            motor_on: list[float] = []
            stop = threading.Event()

            def watch() -> None:
                while not stop.is_set():
                    if mcu.motors_on()[1]:
                        motor_on.append(time.perf_counter())
                        return
                    time.sleep(0.0005)

            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
            src = LeaderSource(leader, c.kin, alerts=alerts, device=device)
            c.run_episode(TraceParams(max_duration_s=duration_s), source=src, subscribers=(_Targets(),),
                          timeout=duration_s + 60)
            stop.set()
            device.close()
        finally:
            c.close()
    reads = np.array(leader.reads[-len(targets):]) if targets else np.zeros(0)
    n = min(len(reads), len(targets))
    lat = (np.array(targets[-n:]) - reads[-n:]) * 1e3 if n else np.zeros(0)
    alert = (motor_on[0] - crossings[0]) * 1e3 if motor_on and crossings else None
    return {"leader_to_target_ms": lat, "alert_ms": alert}


def _recording(duration_s: float) -> dict:
    """A real-time recording of ``duration_s``: the frame intervals of the file."""
    from vitac.runtime.control import TraceParams
    from vitac.runtime.episode import Episode
    from vitac.runtime.teleop.haptic_alerts import HapticAlerts
    from vitac.runtime.teleop.leader_source import LeaderSource
    from vitac.runtime.teleop.sim_leader import SimLeader

    with tempfile.TemporaryDirectory() as tmp:
        c = _controller(Path(tmp))
        try:
            q0 = c.plant.robot.read_state().joint_positions.copy()
            leader = SimLeader(c.plant, drill=lambda t: q0 + 0.01 * np.sin(2 * np.pi * 0.5 * t))  # a slow sway
            leader.connect()
            src = LeaderSource(leader, c.kin, alerts=HapticAlerts())
            s = c.run_episode(TraceParams(max_duration_s=duration_s), source=src, timeout=duration_s + 60)
            with Episode.open(s.path) as ep:
                ts = np.asarray(ep.timestamps, float)
        finally:
            c.close()
    dt = np.diff(ts) * 1e3
    return {"interval_ms": dt, "rate_hz": (len(ts) - 1) / (ts[-1] - ts[0]),
            "dropped": int(np.sum(np.maximum(np.round(dt / (1e3 / 30.0)) - 1, 0)))}


def _dynamixel_reads(n: int) -> dict[str, list[float]]:
    """Read times [ms] of the replica over the fake bus (wire time emulated) at 1 Mbit/s and 57600."""
    from vitac.runtime.teleop.dynamixel_leader import DynamixelLeader, DynamixelLeaderConfig
    from vitac.runtime.teleop.fake_dynamixel import FakeDynamixelBus

    left_ids, right_ids = [1, 2, 3, 4, 5, 6, 7, 8], [11, 12, 13, 14, 15, 16, 17, 18]
    arm = {"trigger_open_rad": 0.0, "trigger_closed_rad": -0.8}

    def config(left: str, right: str, baud: int) -> DynamixelLeaderConfig:
        return DynamixelLeaderConfig(left={"port": left, "joint_ids": left_ids[:7], "trigger_id": 8, **arm},
                                     right={"port": right, "joint_ids": right_ids[:7], "trigger_id": 18, **arm},
                                     baud_rate=baud, packet_timeout_margin_ms=300.0)

    def times(lead, k: int) -> list[float]:
        lead.connect()
        try:
            out = []
            for _ in range(k):
                lead.read_raw()
                out.append(lead.read_s * 1e3)
            return out
        finally:
            lead.disconnect()

    with FakeDynamixelBus(left_ids, baud=1_000_000) as a, FakeDynamixelBus(right_ids, baud=1_000_000) as b:
        fast = times(DynamixelLeader(config(a.path, b.path, 1_000_000)), n)
    with FakeDynamixelBus(left_ids + right_ids, baud=57600) as one:
        slow = times(DynamixelLeader(config(one.path, one.path, 57600)), max(3, n // 10))
    return {"dynamixel_read_2_buses_1mbaud": fast, "dynamixel_read_1_bus_57600": slow}


def run(options: BenchOptions) -> BenchReport:
    duration = 10.0 if options.quick else 60.0
    report = BenchReport("teleop", config={"rate_hz": 30, "servo_hz": 250, "recording_s": duration,
                                           "leader": "simulated operator", "haptics": "serial, fake MCU on a pty"})
    lat = _latencies(8.0 if options.quick else 15.0)
    if lat["leader_to_target_ms"].size:
        report.results.append(summarise("leader_to_target", lat["leader_to_target_ms"], "ms"))
        report.results.append(figure("leader_to_command_bound", float(np.percentile(lat["leader_to_target_ms"], 99))
                                     + 4.0, "ms", note="p99 leader->target plus one servo period"))
    if lat["alert_ms"] is not None:
        report.results.append(figure("manipulability_to_vibration", lat["alert_ms"], "ms",
                                     note="plus up to one 33 ms policy period of sampling"))
    for name, samples in _dynamixel_reads(30 if options.quick else 200).items():
        report.results.append(summarise(name, samples, "ms", wire="emulated by the fake bus"))
    rec = _recording(duration)
    report.results.append(summarise("recording_frame_interval", rec["interval_ms"], "ms"))
    report.results.append(figure("recording_rate", rec["rate_hz"], "Hz"))
    report.results.append(figure("recording_dropped_frames", rec["dropped"], "frames"))
    report.baselines.append(figure("paper_frame_interval", 1e3 / 30.0, "ms", source="paper IV-A: 30 Hz"))
    return report
