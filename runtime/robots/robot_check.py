"""Bring-up checks of a real YuMi: both EGM channels, RWS and the grippers, each ok or why not.

What ``vitac robot check --config robot.yaml`` runs after the config loaded. It is read-only:

- **it never moves the robot**: no ``EgmSensor`` message is ever sent (the EGM sockets are
  only read; ``send_to_robot`` is never called, so the controller gets no correction and
  ``EGMRunJoint`` holds the arm where it is), and RWS is only read (``GET``; no variable is
  set, no RAPID started or stopped, no motors switched);
- each EGM channel (left/right): the UDP port can be bound, ``EgmRobot`` feedback arrives
  within the timeout (the RAPID EGM program is running and the UdpUc device points at this
  computer), the motor / RAPID execution / MCI state and the convergence flag as the
  controller reports them in the message, and the joints against the robot description's
  limits (printed in degrees, per arm, in physical order 1, 2, 7, 3, 4, 5, 6);
- RWS (``rws_url``): reachable with Digest auth through ``abb_robot_client`` with
  ``rws_timeout_s`` on every request, as :class:`~vitac.runtime.robots.egm.EgmRobot` does;
  operating mode, controller (motors) state, RAPID execution state;
- the gripper variable the driver writes (``gripper_target`` [mm] in T_ROB_L / T_ROB_R) is
  readable and holds an opening inside the SmartGripper's 0-25 mm.

Every failing line names the port, host or variable and says why in one line.
"""
from __future__ import annotations

import re
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from vitac.runtime.errors import InputError
from vitac.runtime.robots.egm import EgmConfig, _bound_egm, egm_to_joints
from vitac.runtime.robots.rws_grippers import timeout_session
from vitac.runtime.spaces import ARM_JOINT_NAMES, ARMS

__all__ = ["CheckLine", "check_egm", "check_rws", "run_checks", "GRIPPER_TASKS", "GRIPPER_VARIABLE",
           "GRIPPER_MAX_MM"]

#: arm -> the RAPID motion task holding its gripper variable (the driver writes these).
GRIPPER_TASKS = {"left": "T_ROB_L", "right": "T_ROB_R"}
#: The RAPID ``num`` the RWS driver writes the opening to [mm].
GRIPPER_VARIABLE = "gripper_target"
#: The SmartGripper's stroke [mm] (the driver clips commands to 0-25 mm).
GRIPPER_MAX_MM = 25.0
#: How long feedback is sampled after its first packet to measure the rate [s].
SAMPLE_S = 0.2


@dataclass
class CheckLine:
    """One line of the report.

    Attributes:
        name: what was checked (``egm.left.feedback``, ``rws.mode``).
        status: ``ok``, ``fail`` or ``skip`` (not applicable, e.g. no ``rws_url``).
        detail: the value, or why not (one line).
        data: machine-readable values for ``--json``.
    """

    name: str
    status: str
    detail: str
    data: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status != "fail"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _where(host: str, port: int) -> str:
    return f"UDP {host or '*'}:{port}"


def _joint_line(arm: str, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float = 0.0) -> CheckLine:
    i = ARMS.index(arm)
    names = ARM_JOINT_NAMES[7 * i:7 * i + 7]
    lo, hi = lower[7 * i:7 * i + 7], upper[7 * i:7 * i + 7]
    deg = np.rad2deg(q)
    short = [n.removeprefix("yumi_joint_") for n in names]  # 1_l, 2_l, 7_l, ...
    values = " ".join(f"{s}={d:.1f}" for s, d in zip(short, deg))
    out = [f"{n} {np.rad2deg(v):.1f} deg outside [{np.rad2deg(a):.1f}, {np.rad2deg(b):.1f}]"
           for n, v, a, b in zip(names, q, lo, hi) if not (a <= v <= b)]
    data = {"joints_deg": {n: float(d) for n, d in zip(names, deg)}}
    if out:
        return CheckLine(f"egm.{arm}.joints", "fail", f"{values} [deg]; " + "; ".join(out), data)
    near = [n for n, v, a, b in zip(names, q, lo, hi) if not (a + margin <= v <= b - margin)]
    if near:  # the driver clips commands to the margin: its first command would pull these inside
        return CheckLine(f"egm.{arm}.joints", "ok", f"{values} [deg], inside the URDF limits; within "
                         f"limit_margin_rad ({margin:g} rad) of a limit: {', '.join(near)}", data)
    return CheckLine(f"egm.{arm}.joints", "ok", f"{values} [deg], inside the URDF limits", data)


def _state_line(arm: str, port: int, msg: Any) -> CheckLine:
    """Motor, RAPID and MCI state and convergence of one ``EgmRobot`` message."""
    from abb_robot_client._egm_protobuf import egm_pb2 as pb

    def enum_name(has: str, enum: Any, value: int) -> str | None:
        return enum.Name(value) if msg.HasField(has) else None

    motors = enum_name("motorState", pb.EgmMotorState.MotorStateType, msg.motorState.state)
    rapid = enum_name("rapidExecState", pb.EgmRapidCtrlExecState.RapidCtrlExecStateType, msg.rapidExecState.state)
    mci = enum_name("mciState", pb.EgmMCIState.MCIStateType, msg.mciState.state)
    converged = bool(msg.mciConvergenceMet) if msg.HasField("mciConvergenceMet") else None
    data = {"motors": motors, "rapid": rapid, "mci": mci, "convergence_met": converged}
    parts = [f"motors {motors or 'not reported'}", f"RAPID {rapid or 'not reported'}",
             f"MCI {mci or 'not reported'}",
             f"convergence {'not reported' if converged is None else ('met' if converged else 'not met')}"]
    problems = []
    if motors != "MOTORS_ON":
        problems.append("motors are not on (the driver reports the link down)")
    if rapid != "RAPID_RUNNING":
        problems.append("RAPID is not running (the driver reports the link down)")
    if mci == "MCI_ERROR":
        problems.append("EGM motion control reports MCI_ERROR")
    text = ", ".join(parts)
    if problems:
        return CheckLine(f"egm.{arm}.state", "fail", f"port {port}: {text}: " + "; ".join(problems), data)
    return CheckLine(f"egm.{arm}.state", "ok", text, data)


def check_egm(config: EgmConfig, lower: np.ndarray, upper: np.ndarray, timeout_s: float = 3.0,
              clock=time.monotonic) -> list[CheckLine]:
    """Bind each arm's EGM port, wait for feedback and report its state and joints; sends nothing.

    Both ports are bound first and listened to together, so the whole check takes at most
    ``timeout_s`` + :data:`SAMPLE_S`. Only ``receive_from_robot`` is called on the sockets.

    Args:
        config: the ``robot:`` section (``bind_host``, ``ports``).
        lower, upper: (14,) joint limits [rad] (the robot description's).
        timeout_s: how long to wait for each arm's first feedback packet [s].
    """
    lower, upper = np.asarray(lower, dtype=float).reshape(14), np.asarray(upper, dtype=float).reshape(14)
    lines: dict[str, list[CheckLine]] = {arm: [] for arm in ARMS}
    egms: dict[str, Any] = {}
    host = config.bind_host
    try:
        for arm in ARMS:
            port = int(config.ports[arm])
            try:
                egms[arm] = _bound_egm(host, port)
                lines[arm].append(CheckLine(f"egm.{arm}.port", "ok", f"{_where(host, port)} bound",
                                            {"host": host, "port": port}))
            except OSError as exc:
                lines[arm].append(CheckLine(f"egm.{arm}.port", "fail", f"cannot bind {_where(host, port)}: {exc} "
                                            f"(another vitac process, or a wrong bind_host?)",
                                            {"host": host, "port": port}))
        first: dict[str, float] = {}
        last: dict[str, Any] = {}
        count = {arm: 0 for arm in egms}
        stamps: dict[str, list[float]] = {arm: [] for arm in egms}
        t0 = clock()
        deadline = t0 + timeout_s
        while egms:
            now = clock()
            waiting = [a for a in egms if a not in first]
            if not waiting and now >= max(first.values()) + SAMPLE_S:
                break
            if waiting and now >= deadline:
                break
            got = False
            for arm, egm in egms.items():
                ok, state = egm.receive_from_robot(timeout=0.0)
                while ok:
                    got = True
                    now = clock()
                    first.setdefault(arm, now)
                    last[arm] = (state, egm.egm_addr)
                    count[arm] += 1
                    stamps[arm].append(now)
                    ok, state = egm.receive_from_robot(timeout=0.0)
            if not got:
                time.sleep(0.001)
        for arm in egms:
            port = int(config.ports[arm])
            if arm not in first:
                lines[arm].append(CheckLine(
                    f"egm.{arm}.feedback", "fail",
                    f"no EGM feedback on {_where(host, port)} within {timeout_s:g} s (is EGMRunJoint running in "
                    f"{GRIPPER_TASKS[arm]} and its UdpUc device pointing at this computer and port?)",
                    {"port": port}))
                continue
            s = stamps[arm]
            rate = (len(s) - 1) / (s[-1] - s[0]) if len(s) > 1 and s[-1] > s[0] else None
            gap = float(np.max(np.diff(s))) if len(s) > 1 else None
            state, addr = last[arm]
            sender = f"{addr[0]}:{addr[1]}" if addr else "?"
            rate_text = f", {rate:.0f} Hz, largest gap {gap * 1e3:.1f} ms" if rate else ""
            lines[arm].append(CheckLine(
                f"egm.{arm}.feedback", "ok",
                f"from {sender} on port {port} after {first[arm] - t0:.3f} s{rate_text}",
                {"port": port, "sender": sender, "first_after_s": first[arm] - t0, "rate_hz": rate,
                 "max_gap_s": gap, "packets": count[arm]}))
            lines[arm].append(_state_line(arm, port, state.robot_message))
            if state.joint_angles is None:
                lines[arm].append(CheckLine(f"egm.{arm}.joints", "fail",
                                            f"port {port}: the feedback carries no joints (feedBack missing)"))
                continue
            try:
                q = egm_to_joints(state.joint_angles, state.external_axes)
            except InputError as exc:
                lines[arm].append(CheckLine(f"egm.{arm}.joints", "fail", f"port {port}: {exc}"))
                continue
            lines[arm].append(_joint_line(arm, q, lower, upper, config.limit_margin_rad))
    finally:
        for egm in egms.values():
            egm.close()
    return [line for arm in ARMS for line in lines[arm]]


def _rws_error(exc: Exception, config: EgmConfig) -> str:
    """One line for a failed RWS request (requests' nested connection errors cut to their cause)."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    low = text.lower()
    cause = re.search(r"\[Errno -?\d+\][^'\")]*", text)
    if "timed out" in low or "timeout" in low:
        return f"no answer within rws_timeout_s ({config.rws_timeout_s:g} s)"
    if "401" in text:
        return f"{text} (check rws_user/rws_password)"
    if cause:
        return f"cannot connect: {cause.group(0).strip()}"
    return text


def check_rws(config: EgmConfig) -> list[CheckLine]:
    """Read the controller over RWS (GET only): reachability, mode, motors, RAPID, gripper variables."""
    url = config.rws_url
    if not url:
        return [CheckLine("rws", "skip", "rws_url not set: grippers are held, not commanded; "
                                         "controller mode, motors and RAPID state not read")]
    try:
        from abb_robot_client.rws import RWS
    except ImportError as exc:  # pragma: no cover - a dependency of the runtime
        return [CheckLine("rws", "fail", f"abb_robot_client is not installed: {exc}")]
    rws = RWS(url, config.rws_user, config.rws_password)
    rws._session.close()
    rws._session = timeout_session(config.rws_timeout_s)  # as EgmRobot: the library sets no timeout
    lines: list[CheckLine] = []
    reachable = False
    try:
        try:
            mode = rws.get_operation_mode()
        except Exception as exc:  # requests' and the library's bare Exception
            return [CheckLine("rws.reachable", "fail", f"RWS {url}: GET rw/panel/opmode failed: "
                                                       f"{_rws_error(exc, config)}", {"url": url})]
        reachable = True
        lines.append(CheckLine("rws.reachable", "ok", f"{url} answered as {config.rws_user!r} (Digest auth)",
                               {"url": url}))
        manual = {"MANR": "manual reduced speed: hold the enabling device; the controller caps the TCP at 250 mm/s",
                  "MANF": "manual full speed: hold the enabling device"}
        if str(mode).upper() == "AUTO":
            lines.append(CheckLine("rws.mode", "ok", "AUTO", {"mode": mode}))
        elif str(mode).upper() in manual:
            lines.append(CheckLine("rws.mode", "ok", f"{mode} ({manual[str(mode).upper()]})", {"mode": mode}))
        else:
            lines.append(CheckLine("rws.mode", "fail", f"RWS {url}: operating mode {mode} (expected AUTO or "
                                                       f"manual; a mode change is pending or undefined)",
                                   {"mode": mode}))
        for name, get, want, what in (
                ("rws.motors", rws.get_controller_state, "motoron", "controller state"),
                ("rws.rapid", lambda: rws.get_execution_state().ctrlexecstate, "running", "RAPID execution")):
            try:
                value = get()
            except Exception as exc:
                lines.append(CheckLine(name, "fail", f"RWS {url}: reading the {what} failed: "
                                                     f"{_rws_error(exc, config)}"))
                continue
            if value == want:
                lines.append(CheckLine(name, "ok", str(value), {"state": value}))
            else:
                lines.append(CheckLine(name, "fail", f"RWS {url}: {what} is {value!r}, expected {want!r}",
                                       {"state": value}))
        for arm in ARMS:
            task = GRIPPER_TASKS[arm]
            var = f"{task}/{GRIPPER_VARIABLE}"
            name = f"gripper.{arm}"
            try:
                raw = rws.get_rapid_variable(GRIPPER_VARIABLE, task)
            except Exception as exc:
                lines.append(CheckLine(name, "fail", f"RWS {url}: reading RAPID {var} failed: "
                                                     f"{_rws_error(exc, config)}", {"variable": var}))
                continue
            try:
                mm = float(raw)
            except (TypeError, ValueError):
                lines.append(CheckLine(name, "fail", f"RAPID {var} = {raw!r} is not a num [mm]",
                                       {"variable": var, "value": raw}))
                continue
            data = {"variable": var, "value": raw, "opening_m": mm / 1e3}
            if np.isfinite(mm) and 0.0 <= mm <= GRIPPER_MAX_MM:
                lines.append(CheckLine(name, "ok", f"RAPID {var} = {mm:g} mm", data))
            else:
                lines.append(CheckLine(name, "fail", f"RAPID {var} = {mm:g} mm, outside 0-{GRIPPER_MAX_MM:g} mm",
                                       data))
    finally:
        if reachable:
            rws.close()  # GET /logout, then the session
        else:
            rws._session.close()
    return lines


def run_checks(config: EgmConfig, lower: np.ndarray, upper: np.ndarray, timeout_s: float = 3.0) -> list[CheckLine]:
    """Every EGM and RWS check of :mod:`this module <vitac.runtime.robots.robot_check>`; nothing is sent."""
    return check_egm(config, lower, upper, timeout_s) + check_rws(config)
