"""ABB EGM backend against a fake controller on loopback UDP speaking EGM's protobuf messages."""
from __future__ import annotations

import time

import numpy as np
import pytest

from vitac.runtime.robots.egm import EgmConfig, EgmRobot, LinkError, egm_to_joints, joints_to_egm
from vitac.runtime.robots.fake_egm import FakeEgmController

LOWER, UPPER = np.full(14, -2.9), np.full(14, 2.9)
Q0 = np.deg2rad(np.array([-60, -90, 30, 20, 40, 10, 5, 60, -90, -30, 20, -40, 10, -5], dtype=float))


def _robot(**over) -> EgmRobot:
    cfg = EgmConfig(**{"bind_host": "127.0.0.1", "ports": {"left": 0, "right": 0}, "connect_timeout_s": 3.0, **over})
    robot = EgmRobot(cfg, LOWER, UPPER)
    robot.bind()
    return robot


def _wait(pred, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def test_axis_seven_travels_in_the_external_axis_field():
    """Our (1, 2, 7, 3, 4, 5, 6) radians map to EGM joints (1..6) and externalJoints[0] = axis 7, in degrees."""
    q = np.deg2rad([10.0, 20.0, 70.0, 30.0, 40.0, 50.0, 60.0])
    joints, external = joints_to_egm(q)
    np.testing.assert_allclose(joints, [10, 20, 30, 40, 50, 60])
    np.testing.assert_allclose(external, [70])
    np.testing.assert_allclose(egm_to_joints(joints, external), q)


def test_feedback_without_axis_seven_is_refused():
    """Feedback that lacks the external axis raises InputError naming the field."""
    from vitac.runtime.errors import InputError

    with pytest.raises(InputError, match="externalJoints"):
        egm_to_joints(np.zeros(6), None)


def test_state_is_read_from_egm_feedback_in_radians():
    """read_state returns the fake controller's joints (sent in degrees, axis 7 external) in radians."""
    robot = _robot()
    with FakeEgmController(robot.ports, Q0) as fake:
        robot.connect()
        state = robot.read_state()
        assert state.connected
        np.testing.assert_allclose(state.joint_positions, Q0, atol=1e-9)
    robot.close()


def test_commands_reach_the_controller_and_the_arm_follows():
    """Joint commands arrive as EgmSensor corrections (degrees, axis 7 external) and the fed-back arm converges."""
    robot = _robot()
    target = Q0 + 0.05
    with FakeEgmController(robot.ports, Q0) as fake:
        robot.connect()
        sent = None
        for _ in range(60):
            sent = robot.command_joints(target, np.full(14, 0.1))
            time.sleep(0.004)
        assert _wait(lambda: np.allclose(robot.read_state().joint_positions, target, atol=1e-6))
        np.testing.assert_allclose(sent, target)
        msg = fake.last_sensor["left"]
        np.testing.assert_allclose(list(msg.planned.joints.joints), np.rad2deg(target[[0, 1, 3, 4, 5, 6]]))
        np.testing.assert_allclose(list(msg.planned.externalJoints.joints), np.rad2deg(target[[2]]))
        np.testing.assert_allclose(fake.last_speed_ref["right"], np.rad2deg(0.1), atol=1e-9)
    robot.close()


def test_commands_are_clipped_to_limits_and_step_size():
    """A command past a limit is clipped inside it, and a jump is limited to max_step_rad per command."""
    robot = _robot(max_step_rad=0.01)
    with FakeEgmController(robot.ports, Q0) as fake:
        robot.connect()
        wild = Q0.copy()
        wild[0] = 10.0
        sent = robot.command_joints(wild)
        assert sent[0] == pytest.approx(Q0[0] + 0.01)
        for _ in range(1000):
            sent = robot.command_joints(wild)
        assert sent[0] == pytest.approx(UPPER[0] - robot.config.limit_margin_rad)
    robot.close()


def test_lost_feedback_shows_as_disconnected():
    """When the controller stops sending (or turns the motors off) the state says connected=False."""
    robot = _robot(feedback_timeout_s=0.03)
    with FakeEgmController(robot.ports, Q0) as fake:
        robot.connect()
        assert robot.read_state().connected
        fake.sending = False
        assert _wait(lambda: not robot.read_state().connected)
        fake.sending = True
        assert _wait(lambda: robot.read_state().connected)
        fake.motors_on = False
        assert _wait(lambda: not robot.read_state().connected)
    robot.close()


def test_connect_times_out_with_the_ports_in_the_message():
    """connect() with no controller raises LinkError naming the arms and ports."""
    robot = _robot(connect_timeout_s=0.1)
    with pytest.raises(LinkError, match="left, right"):
        robot.connect()
    robot.close()


def test_the_step_clip_is_each_joints_rated_speed_over_one_servo_period():
    """A far command moves each joint at most velocity_limit x 4 ms x 1.05 (0.0132 rad on joints 1, 2, 7, 3)."""
    from vitac.runtime.kinematics import YumiKinematics

    step = YumiKinematics().velocity_limit * 0.004 * 1.05
    robot = _robot()
    with FakeEgmController(robot.ports, Q0) as fake:
        robot.connect()
        robot.command_joints(Q0 + 1.0)
        assert _wait(lambda: len(fake.sent_commands()) >= 1)
        first = fake.sent_commands()[0]  # what the controller received, not what was asked
        np.testing.assert_allclose(first - Q0, step, atol=1e-9)
        assert step[:4].max() < 0.0133 and step[4:7].min() > 0.029
    robot.close()


def test_reanchor_starts_the_next_command_at_the_measurement_and_refuses_stale_feedback():
    """After the arm was moved, a re-anchored command starts from the measured joints; without fresh
    feedback reanchor raises LinkError naming the arm and the feedback age."""
    robot = _robot()
    moved = Q0.copy()
    moved[7] += 0.3
    with FakeEgmController(robot.ports, Q0) as fake:
        robot.connect()
        robot.command_joints(Q0)
        assert _wait(lambda: min(fake.received.values()) >= 1)  # in before the hand moves the arm
        fake.move_by_hand(moved)
        assert _wait(lambda: np.allclose(robot.read_state().joint_positions, moved, atol=1e-9))
        np.testing.assert_allclose(robot.reanchor(), moved, atol=1e-9)
        n = len(fake.commands["left"])
        robot.command_joints(Q0)  # the old pose: one step from the measurement, not a return
        assert _wait(lambda: len(fake.sent_commands(n)) >= 1)
        first = fake.sent_commands(n)[0]
        assert np.all(np.abs(first - moved) <= robot.max_step + 1e-9)
        fake.sending = False
        assert _wait(lambda: not robot.read_state().connected)
        with pytest.raises(LinkError, match="measured state: EGM left arm: no feedback within"):
            robot.reanchor()
    robot.close()


def test_read_state_from_two_threads_never_goes_back_in_time():
    """Two threads reading at once: the state returned later is never older (one drainer at a time)."""
    import threading

    gate, armed = threading.Event(), threading.Event()

    def clock():  # holds thread A right after it took a packet off the socket, until B has read
        if threading.current_thread().name == "reader-a" and armed.is_set():
            armed.clear()
            gate.wait(0.3)
        return time.monotonic()

    cfg = EgmConfig(bind_host="127.0.0.1", ports={"left": 0, "right": 0}, connect_timeout_s=3.0)
    robot = EgmRobot(cfg, LOWER, UPPER, clock=clock)
    robot.bind()
    with FakeEgmController(robot.ports, Q0, max_speed=0.5) as fake:
        robot.connect()
        with fake._lock:
            fake.target = Q0 + 1.0  # the arm moves on its own: joint 1 rises with time
        out = []

        def read_a():
            state = robot.read_state()
            out.append(("a", state.joint_positions[0]))

        time.sleep(0.02)  # packets waiting
        armed.set()
        a = threading.Thread(target=read_a, name="reader-a")
        a.start()
        time.sleep(0.05)  # more packets; A holds an old one
        fake.sending = False  # no packet after B's read: what A returns is what it drained
        time.sleep(0.01)
        out.append(("b", robot.read_state().joint_positions[0]))
        gate.set()
        a.join(2.0)
        assert [who for who, _ in out] in (["a", "b"], ["b", "a"])
        assert out[1][1] >= out[0][1], out  # the later answer is at least as new
    robot.close()
