"""The controller on the ABB EGM backend against the fake controller (loopback UDP) with replayed cameras."""
from __future__ import annotations

import time

import numpy as np
import pytest
from control_fixtures import HoldPolicy

from vitac.runtime.camera import Camera, Frame
from vitac.runtime.capture import ReplayCamera
from vitac.runtime.control import ControllerState, HardwarePlant, TraceParams, TracingController
from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.episode import Episode
from vitac.runtime.robots.egm import EgmConfig, EgmRobot
from vitac.runtime.robots.fake_egm import FakeEgmController
from vitac.runtime.robots.fake_rws import FakeRwsController
from vitac.runtime.sim.env import SimEnvironment
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.tactile import TactilePad


def _sim_scene_and_replayed_cameras():
    """A simulated cable scene (its robot start joints) and its frames replayed as cameras."""
    env = SimEnvironment("cable", seed=0, config=SimConfig(top_size_px=(64, 64),
                                                           pad=TactilePad(image_width_px=96, image_height_px=96)))
    frames = {"top": [], "tactile": []}
    for _ in range(8):
        env.step_for(0.02)
        for name in frames:
            frames[name].append(env.cameras[name].read().image)
    cameras = {n: ReplayCamera(np.stack(f), name=n, fps=30.0, loop=True, realtime=True) for n, f in frames.items()}
    return env, cameras


def _loopback_egm(kin, q0, **config):
    """An EgmRobot bound to free loopback ports and the fake controller's arms at ``q0`` (started)."""
    robot = EgmRobot(EgmConfig(bind_host="127.0.0.1", ports={"left": 0, "right": 0}, **config), kin.lower, kin.upper)
    robot.bind()
    return robot, FakeEgmController(robot.ports, q0).start()


def test_controller_streams_to_egm_and_records_a_robot_episode(tmp_path):
    """Real-time run over EGM: hundreds of EgmSensor commands reach the fake arms, the stop is controlled,
    the episode is recorded as a robot run awaiting its label."""
    env, cameras = _sim_scene_and_replayed_cameras()
    kin = env.kinematics
    robot, fake = _loopback_egm(kin, env.q_start)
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


def _free_udp_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _servo_process_owning_a_fake_controller():
    """The sim scene, a FakeEgmController on two free loopback ports, and a ServoProcess whose child owns them."""
    from vitac.runtime.control import ControllerConfig
    from vitac.runtime.control.servo_process import ServoProcess
    from vitac.runtime.control.streaming import streamer_limits

    env, cameras = _sim_scene_and_replayed_cameras()
    kin = env.kinematics
    left, right = _free_udp_ports(2)
    fake = FakeEgmController({"left": left, "right": right}, env.q_start).start()
    cfg = ControllerConfig(servo_process=True, servo_priority=None, deadline_fault=False)
    servo = ServoProcess(**streamer_limits(kin, cfg), priority=None,
                         robot={"kind": "egm", "config": EgmConfig(bind_host="127.0.0.1",
                                                                   ports={"left": left, "right": right}).model_dump(),
                                "lower": kin.lower, "upper": kin.upper})
    return env, cameras, fake, cfg, servo


def test_servo_process_owns_the_egm_link_and_streams_to_the_fake_controller(tmp_path):
    """servo_process on EGM: the child binds the ports and sends every command; the parent sees the
    feedback through ServoRobot; the run ends in a controlled stop with the robot episode recorded."""
    from vitac.runtime.control.servo_process import ServoRobot

    env, cameras, fake, cfg, servo = _servo_process_owning_a_fake_controller()
    kin = env.kinematics
    try:
        robot = ServoRobot(servo)
        state = robot.read_state()
        assert state.connected
        np.testing.assert_allclose(state.joint_positions, env.q_start, atol=1e-3)
        plant = HardwarePlant(robot, cameras, object_name="cable")
        c = TracingController(plant, HoldPolicy(drift=(0.0, -0.02, 0.0)), kin, cfg, episodes_dir=tmp_path,
                              realtime=True, servo=servo)
        s = c.run_episode(TraceParams(max_duration_s=1.0), timeout=60)
        assert s.state == ControllerState.STOPPED, s.fault
        assert fake.received["left"] > 100 and fake.received["right"] > 100
        moved = np.abs(fake.joints() - env.q_start)
        assert moved[:7].max() < 1e-3 < moved[7:].max()
        assert s.timing["servo_ticks"] > 100
        ep = Episode.open(s.path)
        assert not ep.meta.sim and len(ep) >= 10
        c.close()
        assert not servo.alive
    finally:
        servo.close()
        fake.stop()


def test_servo_process_reports_an_egm_link_that_never_comes_up():
    """No fake controller: the child's connect fails and the parent raises with the robot's message."""
    import pytest

    from vitac.runtime.control.servo_process import ServoProcess
    from vitac.runtime.errors import ControllerError

    left, right = _free_udp_ports(2)
    with pytest.raises(ControllerError, match="no EGM feedback"):
        ServoProcess(0.004, np.ones(14), 8.0, 80.0, -np.ones(14), np.ones(14), priority=None,
                     robot={"kind": "egm", "config": EgmConfig(bind_host="127.0.0.1", connect_timeout_s=0.3,
                                                               ports={"left": left, "right": right}).model_dump(),
                            "lower": -np.ones(14), "upper": np.ones(14)})


def _moved_by_hand(q: np.ndarray) -> np.ndarray:
    """The start joints with the right arm's first joint turned -0.3 rad, away from the left arm (lead-through)."""
    moved = np.asarray(q, float).copy()
    moved[7] -= 0.3
    return moved


def _assert_first_command_at(fake: FakeEgmController, start: int, measured: np.ndarray, kin) -> None:
    """The first command the fake controller received from ``start`` on is within one step of ``measured``."""
    step = kin.velocity_limit * 0.004 * 1.05  # EgmConfig's step clip: rated speed x period x 1.05
    first = fake.sent_commands(start)[0]
    off = np.abs(first - measured)
    assert np.all(off <= step + 1e-6), f"first command {off.max():.3f} rad from the measurement (joint {off.argmax()})"


def test_in_process_run_after_the_arm_was_moved_starts_from_the_measurement(tmp_path):
    """HardwarePlant + EgmRobot: after run 1 the arm is moved 0.3 rad by hand; run 2's first command sent
    is within one step of where the arm is, not a step back toward where run 1 ended."""
    env, cameras = _sim_scene_and_replayed_cameras()
    kin = env.kinematics
    robot, fake = _loopback_egm(kin, env.q_start)
    try:
        plant = HardwarePlant(robot, cameras, object_name="cable")
        c = TracingController(plant, HoldPolicy(drift=(0.0, -0.02, 0.0)), kin, episodes_dir=tmp_path, realtime=True)
        c.config.deadline_fault = False
        s = c.run_episode(TraceParams(max_duration_s=0.3), timeout=60)
        assert s.state == ControllerState.STOPPED, s.fault
        moved = _moved_by_hand(fake.joints())
        fake.move_by_hand(moved)
        start = len(fake.commands["left"])
        s = c.run_episode(TraceParams(max_duration_s=0.3), timeout=60)
        assert s.state == ControllerState.STOPPED, s.fault
        _assert_first_command_at(fake, start, moved, kin)
        c.close()
    finally:
        fake.stop()


def test_servo_process_run_after_the_arm_was_moved_starts_from_the_measurement(tmp_path):
    """ServoProcess(robot=...) + ServoRobot: the child re-anchors on the run's reset/resume, so run 2's
    first command sent is within one step of the moved arm; with no fresh feedback a start is refused
    with the child's reason, and the child sends nothing."""
    import pytest

    from vitac.runtime.control.servo_process import ServoRobot
    from vitac.runtime.errors import ControllerError

    env, cameras, fake, cfg, servo = _servo_process_owning_a_fake_controller()
    kin = env.kinematics
    try:
        robot = ServoRobot(servo)
        plant = HardwarePlant(robot, cameras, object_name="cable")
        c = TracingController(plant, HoldPolicy(drift=(0.0, -0.02, 0.0)), kin, cfg, episodes_dir=tmp_path,
                              realtime=True, servo=servo)
        s = c.run_episode(TraceParams(max_duration_s=0.3), timeout=60)
        assert s.state == ControllerState.STOPPED, s.fault
        moved = _moved_by_hand(fake.joints())
        fake.move_by_hand(moved)
        start = len(fake.commands["left"])
        s = c.run_episode(TraceParams(max_duration_s=0.3), timeout=60)
        assert s.state == ControllerState.STOPPED, s.fault
        _assert_first_command_at(fake, start, moved, kin)

        fake.sending = False
        end = time.monotonic() + 3.0
        while robot.read_state().connected and time.monotonic() < end:
            time.sleep(0.005)
        with pytest.raises(ControllerError, match="measured state.*no feedback within"):
            plant.begin(0)
        sent = fake.received["left"]
        servo.reset(moved)
        servo.resume()
        end = time.monotonic() + 3.0
        rows = []
        while not rows and time.monotonic() < end:
            rows = servo.read_new()
            time.sleep(0.005)
        assert rows and not rows[0].link_ok
        assert "EGM left arm: no feedback within" in servo.failure() and fake.received["left"] == sent
        c.close()
    finally:
        servo.close()
        fake.stop()


class _GripperAwareTactile(Camera):
    """The tactile camera at the hardware edge: the untouched gel while the fake RWS says the right gripper
    is open (> 10 mm), the grasped cable's imprint once it is closed."""

    name = "tactile"

    def __init__(self, rws, untouched: np.ndarray, pressed: np.ndarray):
        self.rws, self.untouched, self.pressed, self.index = rws, untouched, pressed, -1

    def read(self) -> Frame:
        time.sleep(1 / 30)
        self.index += 1
        opened = float(self.rws.values[("T_ROB_R", "gripper_target")]) > 10.0
        return Frame(self.untouched if opened else self.pressed, time.monotonic(), self.index)


def test_bringup_against_the_fake_egm_and_rws_controllers(tmp_path):
    """Real time over EGM + RWS: home from a posture moved by hand, then the pre-trace to the taught start
    posture (open over RWS, slow checked move, reference, close, contact) and a trace from there."""
    env, cameras = _sim_scene_and_replayed_cameras()
    kin = env.kinematics
    pressed = env.cameras["tactile"].read().image
    untouched = env.tactile_reference()
    with FakeRwsController() as rws:
        robot, fake = _loopback_egm(kin, kin.ready_posture(), rws_url=rws.url)
        try:
            cameras["tactile"] = _GripperAwareTactile(rws, untouched, pressed)
            plant = HardwarePlant(robot, cameras, object_name="cable")
            c = TracingController(plant, HoldPolicy(), kin, episodes_dir=tmp_path, realtime=True,
                                  config=ControllerConfig(deadline_fault=False,
                                                          bringup={"start_joints_rad": env.q_start.tolist(),
                                                                   "settle_s": 0.1}))
            fake.move_by_hand(kin.ready_posture() + 0.05)
            time.sleep(0.05)
            home = c.move("home")
            assert home.ok, home.format()
            np.testing.assert_allclose(fake.joints(), kin.ready_posture(), atol=5e-3)
            report = c.prepare()
            assert report.ok, report.format()
            np.testing.assert_allclose(fake.joints(), env.q_start, atol=5e-3)
            assert float(rws.values[("T_ROB_R", "gripper_target")]) == 0.0  # closed after opening to 20 mm
            assert any(b == {"value": "20.0"} for _, _, b in rws.requests)
            s = c.run_episode(TraceParams(max_duration_s=0.5), timeout=60)
            assert s.state == ControllerState.STOPPED, s.fault
            c.close()
        finally:
            fake.stop()


def test_a_real_sensor_without_a_reference_refuses_the_start(tmp_path):
    """The hardware extractor needs a reference: without a calibration or a pre-trace the start is refused
    (the gel estimated from the frame would report the LED hotspot as a contact)."""
    from vitac.runtime.contact import ContactConfig, ContactExtractor
    from vitac.runtime.control.states import StartRefused

    env, cameras = _sim_scene_and_replayed_cameras()
    kin = env.kinematics
    robot, fake = _loopback_egm(kin, env.q_start)
    try:
        plant = HardwarePlant(robot, cameras, object_name="cable")
        c = TracingController(plant, HoldPolicy(), kin, episodes_dir=tmp_path, realtime=True,
                              extractor=ContactExtractor(ContactConfig(require_reference=True)))
        with pytest.raises(StartRefused, match="no tactile reference"):
            c.start(TraceParams(max_duration_s=0.5))
        assert not list(tmp_path.glob("*.hdf5*"))
        c.extractor.set_reference(env.tactile_reference())
        s = c.run_episode(TraceParams(max_duration_s=0.5), timeout=60)
        assert s.fault is None or s.fault.kind.value != "internal"
        c.close()
    finally:
        fake.stop()
