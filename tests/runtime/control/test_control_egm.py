"""The controller on the ABB EGM backend against the fake controller (loopback UDP) with replayed cameras."""
from __future__ import annotations

import numpy as np
from control_fixtures import HoldPolicy

from vitac.runtime.capture import ReplayCamera
from vitac.runtime.control import ControllerState, HardwarePlant, TraceParams, TracingController
from vitac.runtime.episode import Episode
from vitac.runtime.robots.egm import EgmConfig, EgmRobot
from vitac.runtime.robots.fake_egm import FakeEgmController
from vitac.runtime.sim.env import SimEnvironment
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.tactile import TactilePad


def test_controller_streams_to_egm_and_records_a_robot_episode(tmp_path):
    """Real-time run over EGM: hundreds of EgmSensor commands reach the fake arms, the stop is controlled,
    the episode is recorded as a robot run awaiting its label."""
    env = SimEnvironment("cable", seed=0, config=SimConfig(top_size_px=(64, 64),
                                                           pad=TactilePad(image_width_px=96, image_height_px=96)))
    frames = {"top": [], "tactile": []}
    for _ in range(8):
        env.step_for(0.02)
        for name in frames:
            frames[name].append(env.cameras[name].read().image)
    cameras = {n: ReplayCamera(np.stack(f), name=n, fps=30.0, loop=True, realtime=True) for n, f in frames.items()}
    kin = env.kinematics
    robot = EgmRobot(EgmConfig(bind_host="127.0.0.1", ports={"left": 0, "right": 0}), kin.lower, kin.upper)
    robot.bind()
    fake = FakeEgmController(robot.ports, env.q_start).start()
    try:
        plant = HardwarePlant(robot, cameras, object_name="cable")
        c = TracingController(plant, HoldPolicy(drift=(0.0, -0.02, 0.0)), kin,
                              episodes_dir=tmp_path, realtime=True)
        c.config.deadline_fault = False  # the test machine may be loaded; timing is the bench's job
        s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=60)
        assert s.state == ControllerState.STOPPED, s.fault
        assert fake.received["left"] > 100 and fake.received["right"] > 100
        q = fake.joints()
        assert np.all(q >= kin.lower) and np.all(q <= kin.upper)
        moved = np.abs(q - env.q_start)
        assert moved[:7].max() < 1e-3 < moved[7:].max()  # the right arm slid, the left one held
        ep = Episode.open(s.path)
        assert not ep.meta.sim and ep.outcome["labelled"] is False and ep.outcome["outcome"] is None
        assert len(ep) >= 10
        c.close()
    finally:
        fake.stop()
