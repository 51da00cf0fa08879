"""``vitac robot check``: the read-only bring-up check against FakeEgmController + FakeRwsController on loopback.

All ok; one arm's controller silent -> its feedback line fails naming the port; RWS down -> its
line fails naming the host; a bad config exits 2; and nothing is ever sent to the robot (the
fake EGM controller receives no command, RWS sees only GETs).
"""
from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from vitac.runtime.robots.egm import EgmConfig
from vitac.runtime.robots.fake_egm import FakeEgmController
from vitac.runtime.robots.fake_rws import FakeRwsController
from vitac.runtime.robots.robot_check import _joint_line, _state_line, check_egm, run_checks

LOWER, UPPER = np.full(14, -2.9), np.full(14, 2.9)  # [rad]
Q0 = np.deg2rad(np.array([-60, -90, 30, 20, 40, 10, 5, 60, -90, -30, 20, -40, 10, -5], dtype=float))


class PanelRws(FakeRwsController):
    """The fake RWS plus the read-only panel and execution resources of an IRC5 (RWS 1.0 JSON)."""

    def __init__(self) -> None:
        super().__init__()
        self.panel = {"/rw/panel/opmode": {"_type": "pnl-opmode", "opmode": "AUTO"},
                      "/rw/panel/ctrlstate": {"_type": "pnl-ctrlstate", "ctrlstate": "motoron"},
                      "/rw/rapid/execution": {"_type": "rap-execution", "ctrlexecstate": "running",
                                              "cycle": "forever"}}

    def _route(self, method, uri, body, auth, session):
        path = urlsplit(uri).path
        if path not in self.panel or method != "GET":
            return super()._route(method, uri, body, auth, session)
        headers = {}
        if session not in self._sessions:
            if not self._digest_ok(auth, method, uri):
                return super()._route(method, uri, body, auth, session)  # the 401 challenge
            session = "s" + str(len(self._sessions))
            self._sessions.add(session)
            headers["Set-Cookie"] = f"-http-session-={session}; Path=/; HttpOnly"
        return 200, self._json({"_embedded": {"_state": [self.panel[path]]}}), "application/json", headers


def _free_udp_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


@pytest.fixture
def rws() -> Iterator[PanelRws]:
    fake = PanelRws().start()
    fake.values[("T_ROB_L", "gripper_target")] = "10.0"
    try:
        yield fake
    finally:
        fake.stop()


def _by_name(lines):
    return {line.name: line for line in lines}


def _assert_nothing_sent(egm: FakeEgmController, rws: FakeRwsController | None = None) -> None:
    assert egm.received == {"left": 0, "right": 0}
    assert all(len(c) == 0 for c in egm.commands.values())
    if rws is not None:
        assert {m for m, _, _ in rws.requests} == {"GET"}  # RWS read only: nothing set, started or stopped


def test_all_ok_reports_state_and_joints_in_degrees_and_sends_nothing(rws: PanelRws) -> None:
    left, right = _free_udp_ports(2)
    cfg = EgmConfig(bind_host="127.0.0.1", ports={"left": left, "right": right}, rws_url=rws.url)
    with FakeEgmController({"left": left, "right": right}, Q0) as egm:
        lines = run_checks(cfg, LOWER, UPPER, timeout_s=2.0)
        _assert_nothing_sent(egm, rws)
    got = _by_name(lines)
    assert all(line.status == "ok" for line in lines), [(x.name, x.detail) for x in lines if x.status != "ok"]
    assert list(got) == ["egm.left.port", "egm.left.feedback", "egm.left.state", "egm.left.joints",
                         "egm.right.port", "egm.right.feedback", "egm.right.state", "egm.right.joints",
                         "rws.reachable", "rws.mode", "rws.motors", "rws.rapid", "gripper.left", "gripper.right"]
    assert "MOTORS_ON" in got["egm.left.state"].detail and "RAPID_RUNNING" in got["egm.left.state"].detail
    assert "1_l=-60.0 2_l=-90.0 7_l=30.0 3_l=20.0" in got["egm.left.joints"].detail
    assert got["egm.right.joints"].data["joints_deg"]["yumi_joint_7_r"] == pytest.approx(-30.0)
    assert got["egm.left.feedback"].data["rate_hz"] > 50  # 250 Hz nominal; a loaded CI box is slower
    assert got["rws.mode"].detail == "AUTO" and got["rws.motors"].detail == "motoron"
    assert got["rws.rapid"].detail == "running"
    assert got["gripper.left"].detail == "RAPID T_ROB_L/gripper_target = 10 mm"
    assert got["gripper.left"].data["opening_m"] == pytest.approx(0.010)


def test_silent_arm_fails_naming_its_port_and_motors_off_is_reported(rws: PanelRws) -> None:
    left, right, elsewhere = _free_udp_ports(3)
    cfg = EgmConfig(bind_host="127.0.0.1", ports={"left": left, "right": right}, rws_url=rws.url)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", elsewhere))  # the right controller sends elsewhere: silent on our port
    try:
        with FakeEgmController({"left": left, "right": elsewhere}, Q0) as egm:
            egm.motors_on = False
            lines = check_egm(cfg, LOWER, UPPER, timeout_s=0.4)
            _assert_nothing_sent(egm)
    finally:
        sink.close()
    got = _by_name(lines)
    fb = got["egm.right.feedback"]
    assert fb.status == "fail" and f"127.0.0.1:{right}" in fb.detail and "within 0.4 s" in fb.detail
    assert "egm.right.joints" not in got
    assert got["egm.left.feedback"].status == "ok"
    assert got["egm.left.state"].status == "fail" and "MOTORS_OFF" in got["egm.left.state"].detail
    assert f"port {left}" in got["egm.left.state"].detail


def test_port_in_use_and_joint_outside_limits_fail_with_names() -> None:
    left, right = _free_udp_ports(2)
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", right))
    q = Q0.copy()
    q[1] = 2.95  # yumi_joint_2_l past the 2.9 rad test limit
    cfg = EgmConfig(bind_host="127.0.0.1", ports={"left": left, "right": right})
    try:
        with FakeEgmController({"left": left, "right": right}, q) as egm:
            lines = run_checks(cfg, LOWER, UPPER, timeout_s=0.5)
            _assert_nothing_sent(egm)
    finally:
        busy.close()
    got = _by_name(lines)
    assert got["egm.right.port"].status == "fail" and f"127.0.0.1:{right}" in got["egm.right.port"].detail
    joints = got["egm.left.joints"]
    assert joints.status == "fail" and "yumi_joint_2_l 169.0 deg outside [-166.2, 166.2]" in joints.detail
    assert got["rws"].status == "skip"  # no rws_url: the grippers are held


def test_rws_down_fails_naming_the_host() -> None:
    port = _free_udp_ports(1)[0]  # nothing listens on this TCP port either (connection refused)
    url = f"http://127.0.0.1:{port}"
    lines = run_checks(EgmConfig(bind_host="127.0.0.1", ports=dict(zip(("left", "right"), _free_udp_ports(2))),
                                 rws_url=url, rws_timeout_s=0.5), LOWER, UPPER, timeout_s=0.05)
    got = _by_name(lines)
    assert got["rws.reachable"].status == "fail" and url in got["rws.reachable"].detail
    assert "Connection refused" in got["rws.reachable"].detail
    assert "rws.mode" not in got


def test_rws_silent_times_out_naming_the_timeout(rws: PanelRws) -> None:
    rws.delay_s = 1.0  # accepts the connection, then hangs
    lines = run_checks(EgmConfig(bind_host="127.0.0.1", ports=dict(zip(("left", "right"), _free_udp_ports(2))),
                                 rws_url=rws.url, rws_timeout_s=0.2), LOWER, UPPER, timeout_s=0.05)
    line = _by_name(lines)["rws.reachable"]
    assert line.status == "fail" and rws.url in line.detail and "rws_timeout_s (0.2 s)" in line.detail


def test_rws_stopped_rapid_motors_off_and_missing_variable_fail(rws: PanelRws) -> None:
    rws.panel["/rw/panel/ctrlstate"]["ctrlstate"] = "motoroff"
    rws.panel["/rw/rapid/execution"]["ctrlexecstate"] = "stopped"
    del rws.values[("T_ROB_R", "gripper_target")]
    lines = run_checks(EgmConfig(bind_host="127.0.0.1", ports=dict(zip(("left", "right"), _free_udp_ports(2))),
                                 rws_url=rws.url), LOWER, UPPER, timeout_s=0.05)
    got = _by_name(lines)
    assert got["rws.reachable"].status == "ok"
    assert got["rws.motors"].status == "fail" and "'motoroff'" in got["rws.motors"].detail
    assert got["rws.rapid"].status == "fail" and "'stopped'" in got["rws.rapid"].detail
    assert got["gripper.left"].status == "ok"
    assert got["gripper.right"].status == "fail" and "T_ROB_R/gripper_target" in got["gripper.right"].detail


# ------------------------------------------------------------------ the command
def _robot_yaml(tmp_path: Path, ports: dict[str, int], rws_url: str | None) -> Path:
    path = tmp_path / "robot.yaml"
    rws = f"  rws_url: {rws_url}\n" if rws_url else ""
    path.write_text(
        "backend: egm\n"
        "robot:\n"
        "  bind_host: 127.0.0.1\n"
        f"  ports: {{left: {ports['left']}, right: {ports['right']}}}\n"
        f"{rws}"
        "  cameras:\n"
        "    top: {source: 0, width: 1280, height: 720, fps: 30}\n"
        "    tactile: {source: /dev/video2, width: 640, height: 480, fps: 30}\n")
    return path


def _cli(argv: list[str]) -> int:
    from vitac.server import robot_cli

    parser = argparse.ArgumentParser()
    robot_cli.add_arguments(parser)
    return robot_cli.run(parser.parse_args(argv))


def test_command_exit_codes_text_and_json(tmp_path: Path, rws: PanelRws, capsys) -> None:
    left, right = _free_udp_ports(2)
    path = _robot_yaml(tmp_path, {"left": left, "right": right}, rws.url)
    with FakeEgmController({"left": left, "right": right}, Q0) as egm:
        assert _cli(["check", "--config", str(path), "--timeout-s", "2"]) == 0
        out = capsys.readouterr().out
        assert _cli(["check", "--config", str(path), "--timeout-s", "2", "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        _assert_nothing_sent(egm, rws)
    assert out.splitlines()[0].startswith("ok   config ") and out.rstrip().endswith("all ok")
    assert "ok   egm.left.joints" in out
    assert doc["ok"] is True and doc["checks"][0]["name"] == "config" and len(doc["checks"]) == 15

    silent = _robot_yaml(tmp_path, {"left": left, "right": right}, None)  # no controller at all now
    assert _cli(["check", "--config", str(silent), "--timeout-s", "0.2"]) == 1
    out = capsys.readouterr().out
    assert "FAIL egm.left.feedback" in out and f"127.0.0.1:{left}" in out and "2 check(s) failed" in out


def test_bad_config_exits_2_naming_the_field(tmp_path: Path, capsys) -> None:
    path = tmp_path / "robot.yaml"
    path.write_text("backend: egm\nrobot:\n  ports: {left: 6511}\n  cameras: {top: {}, tactile: {}}\n")
    assert _cli(["check", "--config", str(path), "--json"]) == 2
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is False and doc["checks"][0]["name"] == "config"
    assert _cli(["check", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "config file does not exist" in capsys.readouterr().out
    sim = tmp_path / "sim.yaml"
    sim.write_text("backend: sim\n")
    assert _cli(["check", "--config", str(sim)]) == 2
    assert "backend 'egm'" in capsys.readouterr().out


def test_state_line_reads_mci_and_convergence_as_egm_reports_them() -> None:
    from abb_robot_client._egm_protobuf import egm_pb2 as pb

    msg = pb.EgmRobot()
    msg.motorState.state = pb.EgmMotorState.MOTORS_ON
    msg.rapidExecState.state = pb.EgmRapidCtrlExecState.RAPID_RUNNING
    msg.mciState.state = pb.EgmMCIState.MCI_RUNNING
    msg.mciConvergenceMet = True
    line = _state_line("left", 6511, msg)
    assert line.status == "ok" and "MCI MCI_RUNNING, convergence met" in line.detail
    msg.mciState.state = pb.EgmMCIState.MCI_ERROR
    msg.rapidExecState.state = pb.EgmRapidCtrlExecState.RAPID_STOPPED
    line = _state_line("right", 6512, msg)
    assert line.status == "fail" and "port 6512" in line.detail and "RAPID is not running" in line.detail
    assert "MCI_ERROR" in line.detail and line.data["rapid"] == "RAPID_STOPPED"


def test_joint_within_the_driver_margin_is_flagged_not_failed() -> None:
    q = np.zeros(7)
    q[4] = 2.898  # yumi_joint_4_r: inside 2.9, within the 5 mrad margin
    line = _joint_line("right", q, np.r_[LOWER], np.r_[UPPER], margin=0.005)
    assert line.status == "ok" and "limit_margin_rad (0.005 rad) of a limit: yumi_joint_4_r" in line.detail


def test_vitac_robot_is_in_the_command_table(tmp_path: Path, capsys) -> None:
    from vitac.cli import main

    assert main(["robot", "check", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "FAIL config" in capsys.readouterr().out
