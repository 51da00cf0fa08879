"""The MJCF of the MuJoCo tracing scene, built at run time from the project's own YuMi URDF.

:func:`build_scene_xml` writes one MJCF document: the URDF's kinematic tree (joint origins,
axes, limits; the bundled URDF carries no meshes or inertias) as nested bodies, each link
bounded by the capsules of :mod:`vitac.runtime.kinematics.collision` (mass from
``link_density_kg_m3``, arms gravity-compensated), the 14 arm joints position-servoed
(a ``position`` actuator with gain ``kp`` and a ``velocity`` actuator with gain ``kv`` on each
joint: torque ``kp (q_cmd - q) + kv (dq_cmd - dq)``, the commanded velocity as feed-forward),
two parallel fingers per gripper on slide joints driven by force (``motor`` actuators; the
grip law lives in :mod:`vitac.runtime.sim.mujoco.robot`), the table at ``z = 0`` with the
black pad, the top camera at the geometric simulator's pose
(:class:`~vitac.runtime.sim.sim_config.SimConfig`), an orthographic depth camera inside the
right sensing finger ``tactile_camera_behind_m`` behind the gel, looking at the contact,
and the object (:mod:`vitac.runtime.sim.mujoco.objects`).

Frames: TCP ``x`` = the finger closing direction, ``z`` from the fingertips back to the
wrist (URDF comment). Each finger's joint value is its half opening [m]: finger ``a``
(the sensor finger on the right gripper) moves along ``-x``, finger ``b`` along ``+x``, the
opening is their sum. The right pad frame is the kinematics' ``transform_pad_to_tcp``
(``u`` along the object, ``v`` toward the finger opening, normal ``+x``).

Collision bits (``contype``/``conaffinity``): 1 table and torso, 2 left links, 4 right links,
8 the object, 16 the right finger pads, 32 the left finger pads. Links of one arm do not
collide with each other; the distal links of the two arms (link 6, gripper, fingers) are
excluded pairwise, as in the capsule model (the grippers pinch 60 mm apart); link 1 is
mounted on the torso. The object touches the table, the torso and the right pads only; the
left gripper holds its end through an equality constraint.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from vitac.runtime.errors import SimError
from vitac.runtime.kinematics.collision import ARM_CAPSULES, BODY_CAPSULES
from vitac.runtime.sim.mujoco.config import MujocoConfig
from vitac.runtime.sim.sim_config import SimConfig
from vitac.runtime.spaces import ARM_JOINT_NAMES

__all__ = ["build_scene_xml", "urdf_tree", "rpy_to_quat", "BUNDLED_URDF", "ARM_BITS", "FINGER_BITS",
           "OBJECT_BIT", "STATIC_BIT", "finger_joint_names", "tcp_body_name", "SIDES"]

BUNDLED_URDF = Path(__file__).resolve().parents[2] / "assets" / "yumi.urdf"
SIDES = {"left": "l", "right": "r"}
STATIC_BIT, OBJECT_BIT = 1, 8
ARM_BITS = {"left": 2, "right": 4}
FINGER_BITS = {"left": 32, "right": 16}
_DISTAL = ("yumi_link_6_{s}", "yumi_link_7_{s}", "gripper_{s}_base", "yumi_tcp_{s}", "finger_{s}_a", "finger_{s}_b")


def tcp_body_name(arm: str) -> str:
    """MuJoCo body of ``arm``'s TCP (the URDF's ``yumi_tcp_*`` frame)."""
    return f"yumi_tcp_{SIDES[arm]}"


def finger_joint_names(arm: str) -> tuple[str, str]:
    """``arm``'s two finger slide joints (``a``: along TCP ``-x``, ``b``: along ``+x``)."""
    s = SIDES[arm]
    return f"finger_{s}_a", f"finger_{s}_b"


def rpy_to_quat(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF roll-pitch-yaw [rad] -> quaternion ``qw qx qy qz`` of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def urdf_tree(urdf: Path = BUNDLED_URDF) -> dict[str, list[dict]]:
    """parent link -> its child joints ``{name, type, child, xyz, rpy, axis, lower, upper}`` from a URDF.

    Raises:
        SimError: the file cannot be parsed.
    """
    try:
        root = ET.parse(str(urdf)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise SimError(f"cannot read the robot description {str(urdf)!r}: {exc}") from None
    tree: dict[str, list[dict]] = {}
    for j in root.findall("joint"):
        origin, axis, limit = j.find("origin"), j.find("axis"), j.find("limit")
        rec = {"name": j.get("name"), "type": j.get("type"), "child": j.find("child").get("link"),
               "xyz": [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()],
               "rpy": [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()],
               "axis": [float(v) for v in (axis.get("xyz") if axis is not None else "1 0 0").split()],
               "lower": float(limit.get("lower", 0)) if limit is not None else 0.0,
               "upper": float(limit.get("upper", 0)) if limit is not None else 0.0}
        tree.setdefault(j.find("parent").get("link"), []).append(rec)
    return tree


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


def _side_of(link: str) -> str | None:
    for arm, s in SIDES.items():
        if link.endswith(f"_{s}") or link.startswith(f"gripper_{s}_"):
            return arm
    return None


def _capsule_geoms(link: str, side: str | None, density: float) -> str:
    out = []
    for cap in ARM_CAPSULES if side else ():
        if cap.frame.format(side=SIDES[side]) == link:
            bits = ARM_BITS[side]
            other = ARM_BITS["right" if side == "left" else "left"]
            out.append(f'<geom name="{side}_{cap.name}" type="capsule" fromto="{_f(cap.a)} {_f(cap.b)}" '
                       f'size="{cap.radius_m}" density="{density}" contype="{bits}" conaffinity="{STATIC_BIT | other}" '
                       f'rgba="0.85 0.85 0.88 1" group="1"/>')
    return "".join(out)


def _fingers(arm: str, cfg: MujocoConfig, pad_rot_tcp: np.ndarray, view_m: float) -> str:
    """Finger bodies in the TCP body (pads at ``x = -q_a`` and ``x = +q_b``) and, on the right, the depth camera.

    The camera is orthographic with a vertical extent ``view_m``, the sensing region's
    height (``SimConfig.pad.height_m``), so that its pixels are the pad's ``1 / p2m``, the
    scale contact extraction reads them at (square pixels: the width follows).
    """
    s = SIDES[arm]
    hn, hu, hv = cfg.pad_half_size_m
    bits = FINGER_BITS[arm]
    colour = "0.15 0.15 0.15 1"
    pad_affinity = STATIC_BIT | (OBJECT_BIT if arm == "right" else 0)  # the left gripper holds by equality
    out = []
    for name, sign in (("a", -1.0), ("b", 1.0)):
        cam = ""
        if arm == "right" and name == "a":
            e_u, e_v = pad_rot_tcp[:, 0], pad_rot_tcp[:, 1]
            cam = (f'<camera name="tactile" mode="fixed" projection="orthographic" fovy="{view_m:.6g}" '
                   f'pos="{-cfg.tactile_camera_behind_m:.6g} 0 0" xyaxes="{_f(e_u)} {_f(-e_v)}"/>')
        out.append(
            f'<body name="finger_{s}_{name}" gravcomp="1">'
            f'<joint name="finger_{s}_{name}" type="slide" axis="{sign:g} 0 0" range="0 0.025" limited="true" '
            f'damping="0.5" armature="0.01"/>'
            f'<geom name="pad_{s}_{name}" type="box" pos="{sign * hn:.6g} 0 {-0.0015:.6g}" size="{hn} {hu} {hv}" '
            f'mass="0.03" friction="{cfg.pad_friction} 0.005 0.0001" contype="{bits}" '
            f'conaffinity="{pad_affinity}" solimp="{_f(cfg.pinch_solimp)}" rgba="{colour}" group="3"/>{cam}</body>')
    return "".join(out)


def _body(link: str, tree: dict, cfg: MujocoConfig, pad_rot: dict[str, np.ndarray], actuated: list[str],
          view_m: float) -> str:
    side = _side_of(link)
    inner = [_capsule_geoms(link, side, cfg.link_density_kg_m3)]
    if link.startswith("yumi_tcp_"):
        arm = "left" if link.endswith("_l") else "right"
        inner.append(f'<site name="tcp_{SIDES[arm]}" size="0.003"/>')
        inner.append(_fingers(arm, cfg, pad_rot[arm], view_m))
    for j in tree.get(link, []):
        child = j["child"]
        attrs = f'name="{child}" pos="{_f(j["xyz"])}" quat="{_f(rpy_to_quat(j["rpy"]))}"'
        if side or _side_of(child):
            attrs += ' gravcomp="1"'
        joint = ""
        if j["type"] in ("revolute", "continuous"):
            rng = f' range="{j["lower"]:.9g} {j["upper"]:.9g}" limited="true"' if j["type"] == "revolute" else ""
            joint = (f'<joint name="{j["name"]}" type="hinge" axis="{_f(j["axis"])}"{rng} '
                     f'armature="{cfg.joint_armature_kgm2}" damping="0"/>')
            actuated.append(j["name"])
        elif j["type"] != "fixed":
            raise SimError(f"URDF joint {j['name']!r} has type {j['type']!r}; the MuJoCo scene supports "
                           f"revolute, continuous and fixed")
        inner.append(f"<body {attrs}>{joint}{_body(child, tree, cfg, pad_rot, actuated, view_m)}</body>")
    return "".join(inner)


def build_scene_xml(sim: SimConfig, cfg: MujocoConfig, transform_pad_to_tcp: np.ndarray, object_xml: str,
                    object_equality_xml: str = "", urdf: Path = BUNDLED_URDF) -> str:
    """The MJCF document of one tracing scene.

    Args:
        sim: the shared simulator geometry (pad rectangle, top camera, image sizes).
        cfg: engine settings.
        transform_pad_to_tcp: (4, 4) right pad in the right TCP frame (the kinematics').
        object_xml: worldbody MJCF of the object (:func:`~vitac.runtime.sim.mujoco.objects.rod_xml`).
        object_equality_xml: equality constraints of the object (the held end).
        urdf: robot description.

    Raises:
        SimError: the URDF has a joint type the scene cannot build, or lacks an arm joint.
    """
    tree = urdf_tree(urdf)
    pad_rot = {"left": np.eye(3), "right": np.asarray(transform_pad_to_tcp, dtype=float)[:3, :3]}
    actuated: list[str] = []
    robot = _body("world", tree, cfg, pad_rot, actuated, sim.pad.height_m)
    missing = [n for n in ARM_JOINT_NAMES if n not in actuated]
    if missing:
        raise SimError(f"URDF {str(urdf)!r} lacks the arm joints {missing}")
    torso = BODY_CAPSULES[0]
    # the torso capsule lives in the world frame: put it in the static yumi_body frame (z = 0.1)
    torso_geom = (f'<geom name="body" type="capsule" fromto="{_f(np.subtract(torso.a, (0, 0, 0.1)))} '
                  f'{_f(np.subtract(torso.b, (0, 0, 0.1)))}" size="{torso.radius_m}" contype="{STATIC_BIT}" '
                  f'conaffinity="{ARM_BITS["left"] | ARM_BITS["right"] | OBJECT_BIT}" rgba="0.7 0.7 0.75 1" group="1"/>')
    robot = robot.replace('<body name="yumi_body" pos="0 0 0" quat="1 0 0 0">',
                          f'<body name="yumi_body" pos="0 0 0" quat="1 0 0 0">{torso_geom}', 1)
    if torso_geom not in robot:
        raise SimError(f"URDF {str(urdf)!r} has no static 'yumi_body' link at the base origin for the torso")
    x0, x1, y0, y1 = sim.pad_rect_m
    cx, cy = sim.top_view_centre_m
    fovy = math.degrees(2.0 * math.atan(0.5 * sim.top_view_size_m / sim.top_camera_height_m))
    # top camera: image u along -y world, v toward the robot (-x): camera x = -y, camera y = +x
    top = (f'<camera name="top" mode="fixed" pos="{cx} {cy} {sim.top_camera_height_m}" fovy="{fovy:.6g}" '
           f'xyaxes="0 -1 0 1 0 0"/>')
    actuators = []
    for n in ARM_JOINT_NAMES:
        actuators.append(f'<position name="pos_{n}" joint="{n}" kp="{cfg.joint_kp_nm_rad}" ctrllimited="false"/>')
    for n in ARM_JOINT_NAMES:
        actuators.append(f'<velocity name="vel_{n}" joint="{n}" kv="{cfg.joint_kv_nms_rad}" ctrllimited="false"/>')
    for arm in ("left", "right"):
        for j in finger_joint_names(arm):
            actuators.append(f'<motor name="motor_{j}" joint="{j}" ctrllimited="true" '
                             f'ctrlrange="{-cfg.grip_force_n * 10:.6g} {cfg.open_force_n:.6g}"/>')
    excludes = []
    for a in _DISTAL:
        for b in _DISTAL:
            excludes.append(f'<exclude body1="{a.format(s="l")}" body2="{b.format(s="r")}"/>')
    excludes += [f'<exclude body1="yumi_body" body2="yumi_link_1_{s}"/>' for s in ("l", "r")]
    return f"""<mujoco model="vitac_tracing">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep_s}" integrator="Euler" cone="elliptic" impratio="1"/>
  <visual><map znear="0.0005" zfar="5"/><global offwidth="640" offheight="640"/>
    <quality shadowsize="0" offsamples="0"/><headlight ambient="0.45 0.45 0.45" diffuse="0.55 0.55 0.55" specular="0 0 0"/></visual>
  <default><geom solref="{cfg.solref_timeconst_s} 1"/></default>
  <worldbody>
    <geom name="table" type="plane" size="1.2 1.2 0.02" pos="0.4 0 0" rgba="0.55 0.45 0.35 1" contype="{STATIC_BIT}"
          friction="{cfg.table_friction} 0.005 0.0001"
          conaffinity="{ARM_BITS['left'] | ARM_BITS['right'] | OBJECT_BIT | FINGER_BITS['left'] | FINGER_BITS['right']}"/>
    <geom name="black_pad" type="box" pos="{(x0 + x1) / 2} {(y0 + y1) / 2} 0.0002" size="{(x1 - x0) / 2} {(y1 - y0) / 2} 0.0002"
          rgba="0.03 0.03 0.03 1" contype="0" conaffinity="0"/>
    {top}
    {robot}
    {object_xml}
  </worldbody>
  <contact>{"".join(excludes)}</contact>
  <equality>{object_equality_xml}</equality>
  <actuator>{"".join(actuators)}</actuator>
</mujoco>"""
