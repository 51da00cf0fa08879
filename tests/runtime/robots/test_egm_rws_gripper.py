"""EgmRobot's SmartGripper commands over RWS 1.0 (real abb_robot_client) against loopback fakes.

EGM feedback comes from FakeEgmController (UDP), gripper writes go to FakeRwsController (HTTP
Digest auth, RAPID persistent variables), both on 127.0.0.1.
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from vitac.runtime.errors import ControllerError, InputError
from vitac.runtime.robots.egm import EgmConfig, EgmRobot
from vitac.runtime.robots.fake_egm import FakeEgmController
from vitac.runtime.robots.fake_rws import FakeRwsController

LOWER, UPPER = np.full(14, -2.9), np.full(14, 2.9)  # [rad]
Q0 = np.deg2rad(np.array([-60, -90, 30, 20, 40, 10, 5, 60, -90, -30, 20, -40, 10, -5], dtype=float))
TARGETS = (("T_ROB_L", "gripper_target"), ("T_ROB_R", "gripper_target"))


@pytest.fixture
def rws() -> Iterator[FakeRwsController]:
    with FakeRwsController() as fake:
        yield fake


def _connected(rws_url: str | None, **over: object) -> tuple[EgmRobot, FakeEgmController]:
    cfg = EgmConfig(bind_host="127.0.0.1", ports={"left": 0, "right": 0}, connect_timeout_s=3.0,
                    rws_url=rws_url, **over)
    robot = EgmRobot(cfg, LOWER, UPPER)
    robot.bind()
    egm = FakeEgmController(robot.ports, Q0).start()
    robot.connect()
    return robot, egm


def test_gripper_targets_are_written_in_mm_to_both_yumi_tasks(rws: FakeRwsController) -> None:
    """Openings [m] become gripper_target [mm] in T_ROB_L/T_ROB_R after a Digest challenge; clipped to 25 mm."""
    robot, egm = _connected(rws.url)
    try:
        np.testing.assert_allclose(robot.command_grippers(np.array([0.010, 0.004])), [0.010, 0.004])
        assert {k: rws.values[k] for k in TARGETS} == {TARGETS[0]: "10.0", TARGETS[1]: "4.0"}
        np.testing.assert_allclose(robot.read_state().gripper, [0.010, 0.004])

        paths = [p for m, p, _ in rws.requests if m == "POST"]
        assert paths[0] == "/rw/rapid/symbol/data/RAPID/T_ROB_L/gripper_target?action=set&json=1"
        assert paths[-1] == "/rw/rapid/symbol/data/RAPID/T_ROB_R/gripper_target?action=set&json=1"
        assert rws.requests[0][2] == {"value": "10.0"}
        assert rws.statuses[0] == 401 and rws.authorizations[0] is None  # first request: challenged
        assert rws.statuses[1] == 204 and rws.authorizations[1].startswith("Digest ")
        assert 'realm="validusers@robapi.abb"' in rws.authorizations[1]
        assert rws.statuses[2:] == [204]  # the second task rides on the session, no new challenge

        np.testing.assert_allclose(robot.command_grippers([0.05, -0.01]), [0.025, 0.0])
        assert [rws.values[k] for k in TARGETS] == ["25.0", "0.0"]
        assert float(robot._rws._rws.get_rapid_variable_num("gripper_target", "T_ROB_L")) == 25.0  # GET path

        count = len(rws.requests)
        for bad in ([np.nan, 0.01], [0.01, np.inf], [0.01]):
            with pytest.raises(InputError, match="openings"):
                robot.command_grippers(bad)
        assert len(rws.requests) == count  # refused before any request
    finally:
        robot.close()
        egm.stop()


def test_wrong_password_raises_401_and_stores_nothing(rws: FakeRwsController) -> None:
    """A wrong RWS password is challenged twice; a ControllerError names HTTP 401; no value changes."""
    before = dict(rws.values)
    robot, egm = _connected(rws.url, rws_password="wrong")
    try:
        with pytest.raises(ControllerError, match="T_ROB_L/gripper_target.*HTTP error 401"):
            robot.command_grippers([0.01, 0.01])
        assert rws.values == before
        assert set(rws.statuses) == {401} and any(a and a.startswith("Digest ") for a in rws.authorizations)
        np.testing.assert_allclose(robot.read_state().gripper, [0.0, 0.0])
    finally:
        robot.close()
        egm.stop()


def test_unknown_rapid_symbol_raises_the_controller_error_code(rws: FakeRwsController) -> None:
    """A controller without gripper_target in T_ROB_R answers 400 with an RWS status the library raises."""
    from abb_robot_client.rws import RWS, ABBException

    from vitac.runtime.robots.fake_rws import SYMBOL_NOT_FOUND

    del rws.values[TARGETS[1]]
    client = RWS(rws.url, "Default User", "robotics")
    client.set_rapid_variable_num("gripper_target", 1.5, "T_ROB_L")
    assert "-http-session-" in client._session.cookies  # the session cookie of a verified Digest
    with pytest.raises(ABBException, match="T_ROB_R/gripper_target") as err:
        client.set_rapid_variable_num("gripper_target", 1.5, "T_ROB_R")
    assert err.value.code == SYMBOL_NOT_FOUND and rws.statuses[-1] == 400
    assert rws.values == {TARGETS[0]: "1.5"}
    client.close()  # GET /logout ends the session
    assert rws.requests[-1][1] == "/logout?json=1" and rws.statuses[-1] == 204


def test_a_controller_without_the_gripper_module_faults_the_robot_call(rws: FakeRwsController) -> None:
    """EgmRobot turns the RWS 400 (no gripper_target in T_ROB_R) into a ControllerError the controller trips on."""
    del rws.values[TARGETS[1]]
    robot, egm = _connected(rws.url)
    try:
        with pytest.raises(ControllerError, match="T_ROB_R/gripper_target.*symbol not found"):
            robot.command_grippers([0.01, 0.01])
        assert rws.values == {TARGETS[0]: "10.0"}
    finally:
        robot.close()
        egm.stop()


def test_without_rws_url_the_grasp_is_held_and_nothing_is_sent(rws: FakeRwsController) -> None:
    """No rws_url: command_grippers returns the held opening (gripper_assumed_m) and makes no request."""
    robot, egm = _connected(None, gripper_assumed_m=(0.012, 0.003))
    try:
        np.testing.assert_allclose(robot.command_grippers([0.02, 0.02]), [0.012, 0.003])
        assert rws.requests == []
    finally:
        robot.close()
        egm.stop()


def test_a_controller_that_does_not_answer_times_out_with_a_controller_error(rws: FakeRwsController) -> None:
    """RWS accepts the connection but never answers in time: ControllerError after rws_timeout_s, not a hang."""
    import time

    robot, egm = _connected(rws.url, rws_timeout_s=0.2)
    rws.delay_s = 1.0
    try:
        t0 = time.monotonic()
        with pytest.raises(ControllerError, match="T_ROB_L/gripper_target.*rws_timeout_s 0.2 s"):
            robot.command_grippers([0.01, 0.01])
        assert time.monotonic() - t0 < 0.8
    finally:
        robot.close()
        egm.stop()
