"""The robot-controller side in deploy/rapid/ matches what the EGM/RWS driver uses.

Every name and number ``runtime/robots/egm.py`` (and its RWS gripper client
``runtime/robots/rws_grippers.py``) relies on is taken from the driver (its
``EgmConfig`` defaults, or, where it has them only as inline literals, from its source
text) and looked for in the RAPID modules and the SIO configuration: the UDP port of each
arm, the RWS task and variable names the gripper writes (and the fake RWS controller
serves), the gripper's range and unit, the EGM sample time, the seventh axis, the hold on a
stop and the restart after a communication timeout. The page docs/robot-bringup.md and
deploy/robot.example.yaml must name the same things.
"""
from __future__ import annotations

import inspect
import math
import re

import numpy as np
import pytest
import yaml

from conftest import REPO

from vitac.runtime.robots import fake_rws as fake_rws_module
from vitac.runtime.robots import rws_grippers as rws_grippers_module
from vitac.runtime.robots.egm import EgmConfig, joints_to_egm
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS

RAPID = REPO / "deploy" / "rapid"
#: arm -> the module for its motion task (our files: named here, not by the driver)
MODULES = {"left": RAPID / "VitacEgm_L.mod", "right": RAPID / "VitacEgm_R.mod"}
SIO = RAPID / "SIO.cfg"
BRINGUP = REPO / "docs" / "robot-bringup.md"
#: the driver's and the fake controller's source, as imported (the literals live there)
RWS_SOURCE = inspect.getsource(rws_grippers_module)  # the gripper literals live there
FAKE_RWS_SOURCE = inspect.getsource(fake_rws_module)


# ---------------------------------------------------------------- what the driver uses
def driver_gripper_variable() -> str:
    """The RAPID variable ``EgmRobot.command_grippers`` writes over RWS."""
    found = set(re.findall(r"set_rapid_variable_num\(\s*\"(\w+)\"", RWS_SOURCE))
    assert len(found) == 1, f"rws_grippers.py should write exactly one RAPID gripper variable, found {found}"
    return found.pop()


def driver_tasks() -> dict[str, str]:
    """arm -> the RAPID task ``command_grippers`` writes the arm's gripper variable in."""
    m = re.search(r"for\s+i,\s*task\s+in\s+enumerate\(\(\s*\"(\w+)\",\s*\"(\w+)\"\s*\)\)", RWS_SOURCE)
    assert m, "rws_grippers.py: the (left, right) task tuple of RwsGrippers.command not found"
    return dict(zip(ARMS, m.groups()))


def driver_gripper_max_mm() -> float:
    """The largest opening the driver commands, in the RAPID variable's unit [mm]."""
    assert re.search(r"np\.clip\(g,\s*0(?:\.0)?,\s*GRIPPER_MAX_OPENING_M\)", RWS_SOURCE), \
        "rws_grippers.py: the gripper clip np.clip(g, 0.0, GRIPPER_MAX_OPENING_M) not found"
    assert "* 1e3" in RWS_SOURCE, "rws_grippers.py no longer converts the opening to mm"
    return rws_grippers_module.GRIPPER_MAX_OPENING_M * 1e3


def fake_rws_symbols() -> set[tuple[str, str]]:
    """(task, variable) the fake RWS controller serves by default (what the tests run against)."""
    return set(re.findall(r"\(\s*\"(T_\w+)\",\s*\"(\w+)\"\s*\)\s*:", FAKE_RWS_SOURCE))


# ---------------------------------------------------------------- RAPID parsing
def strip_comments(text: str) -> str:
    """RAPID without its ``!`` comments (a ``!`` inside a string literal stays)."""
    out = []
    for line in text.splitlines():
        in_string, cut = False, len(line)
        for i, ch in enumerate(line):
            if ch == '"':
                in_string = not in_string
            elif ch == "!" and not in_string:
                cut = i
                break
        out.append(line[:cut])
    return "\n".join(out)


def statements(text: str) -> list[str]:
    """Every statement of a module, whitespace collapsed, without the closing ``;``."""
    return [" ".join(s.split()) for s in strip_comments(text).split(";") if s.strip()]


def constants(text: str) -> dict[str, tuple[str, str]]:
    """name -> (type, value text) of every CONST declaration."""
    out = {}
    for s in statements(text):
        m = re.search(r"\bCONST\s+(\w+)\s+(\w+)\s*:=\s*(.+)$", s)
        if m:
            out[m.group(2)] = (m.group(1), m.group(3).strip())
    return out


def value(text: str, token: str):
    """A literal's or a CONST's value (number, string, or the raw text)."""
    token = token.strip()
    consts = constants(text)
    if token in consts:
        token = consts[token][1]
    if token.startswith('"') and token.endswith('"'):
        return token[1:-1]
    try:
        return float(token)
    except ValueError:
        return token


def instruction(text: str, name: str) -> tuple[list[str], dict[str, str | bool]]:
    """(required arguments, optional ``\\Arg`` -> value or True) of the one call of ``name``."""
    calls = [s for s in statements(text) if re.match(rf"(?:.*\bTHEN\s+)?{name}\b", s)]
    calls = [re.sub(rf"^.*?\b{name}\b", "", c, count=1) for c in calls]
    assert len(calls) == 1, f"expected one {name} call, found {len(calls)}"
    body = calls[0]
    head, *opts = body.split("\\")
    required = [a.strip() for a in head.split(",") if a.strip()]
    optional: dict[str, str | bool] = {}
    for opt in opts:
        opt = opt.strip().rstrip(",").strip()
        if ":=" in opt:
            key, val = opt.split(":=", 1)
            optional[key.strip()] = val.strip().rstrip(",").strip()
        elif opt:
            optional[opt] = True
    return required, optional


@pytest.fixture(scope="module")
def sources() -> dict[str, str]:
    return {arm: path.read_text() for arm, path in MODULES.items()}


def sio_entries() -> list[dict[str, str]]:
    """The COM_TRP (Transmission Protocol) entries of SIO.cfg as attribute -> value."""
    text = SIO.read_text()
    assert text.startswith("SIO:CFG_"), "SIO.cfg must start with the SIO:CFG_ header"
    section = text.split("COM_TRP:", 1)[1]
    entries = []
    for line in section.splitlines():
        if line.strip().startswith("-Name"):
            entries.append({k: v.strip('"') for k, v in re.findall(r"-(\w+)\s+(\"[^\"]*\"|\S+)", line)})
    return entries


# ---------------------------------------------------------------- tests
def test_driver_and_fake_rws_agree_on_the_rapid_symbols():
    """The fake RWS controller serves exactly the (task, variable) pairs the driver writes."""
    var, tasks = driver_gripper_variable(), driver_tasks()
    assert fake_rws_symbols() == {(tasks[arm], var) for arm in ARMS}


@pytest.mark.parametrize("arm", ARMS)
def test_module_is_for_the_arms_task(sources, arm):
    """Module name = file name, and the task it refuses to run outside of is the driver's task."""
    text, task = sources[arm], driver_tasks()[arm]
    lines = [line.strip() for line in strip_comments(text).splitlines() if line.strip()]
    assert lines[0] == f"MODULE {MODULES[arm].stem}" and lines[-1] == "ENDMODULE"
    assert value(text, "VITAC_TASK") == task
    assert re.search(r"IF\s+GetTaskName\(\)\s*<>\s*VITAC_TASK\s+THEN", strip_comments(text))


@pytest.mark.parametrize("arm", ARMS)
def test_gripper_variable_is_what_rws_writes(sources, arm):
    """A global, task-local ``num`` of the driver's name (RWS path RAPID/<task>/<var>)."""
    text, var = sources[arm], driver_gripper_variable()
    decls = [s for s in statements(text) if re.search(rf"\bPERS\s+\w+\s+{var}\b", s)]
    assert len(decls) == 1, f"{MODULES[arm].name}: one declaration of {var}, found {decls}"
    # num: the driver calls set_rapid_variable_num; TASK: a plain PERS of one name is one
    # variable shared by both tasks; not LOCAL: RWS addresses it without the module name
    assert re.fullmatch(rf"TASK PERS num {var} := [0-9.]+", decls[0]), decls[0]
    assert value(text, "GRIPPER_MAX_MM") == pytest.approx(driver_gripper_max_mm())


@pytest.mark.parametrize("arm", ARMS)
def test_gripper_trap_moves_the_smartgripper_to_the_target(sources, arm):
    """A cyclic timer trap reads the variable, clamps it to the driver's range, and calls g_MoveTo."""
    text, var = sources[arm], driver_gripper_variable()
    code = strip_comments(text)
    trap = re.search(r"TRAP\s+(\w+)(.*?)ENDTRAP", code, re.S)
    assert trap, "no TRAP routine"
    name, body = trap.groups()
    assert re.search(rf"CONNECT\s+(\w+)\s+WITH\s+{name}\s*;", code)
    assert re.search(r"\bITimer\s+GRIPPER_POLL_S\s*,", code)
    assert f":= {var};" in " ".join(body.split())
    assert re.search(r"g_MoveTo\s+target\s*\\NoWait", body)
    assert "GRIPPER_MAX_MM" in body


@pytest.mark.parametrize("arm", ARMS)
def test_egm_setup_uses_the_udp_device_joint_mode_and_a_comm_timeout(sources, arm):
    text, task = sources[arm], driver_tasks()[arm]
    required, optional = instruction(text, "EGMSetupUC")
    mecunit, ident, config, device = required
    assert mecunit == task.removeprefix("T_")  # YuMi: task T_ROB_L drives mechanical unit ROB_L
    assert ident == "egm_id" and value(text, config) == "default"
    assert value(text, device) == task.removeprefix("T_")
    assert optional.get("Joint") is True, "EGM must run in joint mode (the driver streams joints)"
    comm_timeout_s = value(text, optional["CommTimeout"])  # a configured value in the RAPID file, not a timing
    # longer than the driver's own link check: the driver faults first, the robot then holds
    assert isinstance(comm_timeout_s, float)
    assert EgmConfig().feedback_timeout_s < comm_timeout_s <= 5.0


@pytest.mark.parametrize("arm", ARMS)
def test_egm_act_joint_covers_seven_axes_at_the_drivers_sample_time(sources, arm):
    text = sources[arm]
    required, optional = instruction(text, "EGMActJoint")
    assert required == ["egm_id"]
    # the driver sends six joints plus one external axis, physical joint 7: RAPID calls it \J7
    q = np.arange(1.0, 8.0) * 0.1
    joints, external = joints_to_egm(q)
    assert len(joints) == 6 and len(external) == 1
    assert external[0] == pytest.approx(math.degrees(q[ARM_JOINT_NAMES.index("yumi_joint_7_l")]))
    for j in range(1, 8):
        band = value(text, optional[f"J{j}"])
        assert constants(text)[optional[f"J{j}"]][0] == "egm_minmax", band
    lo, hi = (float(x) for x in value(text, optional["J1"]).strip("[]").split(","))
    assert lo < 0 < hi <= 1.0  # [deg]
    assert value(text, optional["SampleRate"]) == round(EgmConfig().servo_period_s * 1e3)
    from vitac.runtime.control.config import ControllerConfig
    from vitac.runtime.kinematics import YumiKinematics

    streamed_deg_s = math.degrees(float(np.max(YumiKinematics().velocity_limit))) * ControllerConfig().velocity_scale
    assert value(text, optional["MaxSpeedDeviation"]) >= streamed_deg_s  # never bends the stream


@pytest.mark.parametrize("arm", ARMS)
def test_egm_run_joint_holds_on_a_stop_and_never_ends_by_convergence(sources, arm):
    text = sources[arm]
    required, optional = instruction(text, "EGMRunJoint")
    assert required == ["egm_id", "EGM_STOP_HOLD"]
    assert all(optional.get(f"J{j}") is True for j in range(1, 8)), optional
    assert value(text, optional["CondTime"]) >= 24 * 3600
    assert value(text, optional["PosCorrGain"]) == 1


@pytest.mark.parametrize("arm", ARMS)
def test_egm_restarts_after_a_communication_timeout(sources, arm):
    """ERR_UDPUC_COMM (the stream stopped) leaves EGMRunJoint; main's loop sets EGM up again."""
    code = strip_comments(sources[arm])
    proc = re.search(r"PROC\s+vitac_run_egm\(\)(.*?)ENDPROC", code, re.S).group(1)
    body, handler = proc.split("ERROR", 1)
    assert body.index("EGMReset") < body.index("EGMGetId") < body.index("EGMSetupUC") < \
        body.index("EGMActJoint") < body.index("EGMRunJoint")
    assert re.search(r"IF\s+ERRNO\s*=\s*ERR_UDPUC_COMM\s+THEN(.*?)TRYNEXT\s*;", handler, re.S)
    main = re.search(r"PROC\s+main\(\)(.*?)ENDPROC", code, re.S).group(1)
    assert re.search(r"WHILE\s+TRUE\s+DO\s+vitac_run_egm\s*;", main)


def test_left_and_right_modules_differ_only_in_the_arm():
    left, right = (MODULES[a].read_text() for a in ARMS)
    swapped = (left.replace("_L", "_R").replace("ROB_L", "ROB_R").replace("LEFT", "RIGHT")
               .replace('ports["left"]', 'ports["right"]').replace("6511", "6512"))
    # the one sentence pointing at the other file
    swapped = swapped.replace("(VitacEgm_R.mod is the same module for T_ROB_R", "(VitacEgm_L.mod is the same module for T_ROB_L")
    assert swapped == right


@pytest.mark.parametrize("arm", ARMS)
def test_sio_udp_device_per_arm_on_the_drivers_port(sources, arm):
    device = value(sources[arm], "EGM_DEVICE")
    entries = [e for e in sio_entries() if e.get("Name") == device]
    assert len(entries) == 1, f"SIO.cfg: one COM_TRP entry named {device}"
    e = entries[0]
    assert e["Type"] == "UDPUC"
    assert int(e["RemotePortNumber"]) == EgmConfig().ports[arm]
    assert e["RemoteAdress"] == "JETSON_IP"  # a placeholder that does not load until edited


def test_example_config_uses_the_same_ports():
    robot = yaml.safe_load((REPO / "deploy" / "robot.example.yaml").read_text())["robot"]
    assert robot.get("ports", EgmConfig().ports) == EgmConfig().ports


def test_bringup_page_names_every_file_name_and_port():
    page = BRINGUP.read_text()
    var, tasks, ports = driver_gripper_variable(), driver_tasks(), EgmConfig().ports
    for arm in ARMS:
        for needle in (tasks[arm], tasks[arm].removeprefix("T_"), str(ports[arm]), MODULES[arm].name):
            assert needle in page, f"docs/robot-bringup.md does not mention {needle}"
    for needle in (var, "SIO.cfg", "JETSON_IP", "689-1", "SmartGripper", "EGM_STOP_HOLD", "ERR_UDPUC_COMM",
                   "vitac serve --check-config"):
        assert needle in page, f"docs/robot-bringup.md does not mention {needle}"
    assert "docs/robot-bringup.md" in (REPO / "README.md").read_text()



def test_robot_check_reads_the_same_names():
    """``vitac robot check`` reads the variables the driver writes and the modules declare."""
    check = pytest.importorskip("vitac.runtime.robots.robot_check")
    assert check.GRIPPER_VARIABLE == driver_gripper_variable()
    assert check.GRIPPER_TASKS == driver_tasks()
