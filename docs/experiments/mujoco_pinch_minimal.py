"""A capsule-chain rod pulled through two force-controlled pads: the sliding pinch alone.

No robot: a gripper body on x and z slides, two pads on normal slides squeezing with
``--grip`` N each, the rod (``--segments`` capsules on ball joints, bending stiffness
``E pi r^4 / (4 ds)``, the cable preset's size and mass) held by its first body at the pad
height ``--height`` and lying along x. After 1 s of settling the gripper slides along x at
``--speed``; with ``--follow K`` it also moves in z toward the mean height of its contacts at
``K`` [1/s] (never below ``--floor`` [m]). Prints every 0.5 s: the rod angle at the pad [deg],
the offset of the contact centroid from the pad centre [mm], the pad's height change [mm],
the number of pad contacts. docs/simulator-mujoco.md (session 6) has what it shows:

    .venv/bin/python docs/experiments/mujoco_pinch_minimal.py                        # lost after ~35 mm
    .venv/bin/python docs/experiments/mujoco_pinch_minimal.py --gravity 0            # no drift
    .venv/bin/python docs/experiments/mujoco_pinch_minimal.py --follow 5             # traced to the end
    .venv/bin/python docs/experiments/mujoco_pinch_minimal.py --follow 5 --height 0.06 --floor 0.038
"""
from __future__ import annotations

import argparse
import math

import mujoco
import numpy as np


def scene(args: argparse.Namespace) -> str:
    n, r, length = args.segments, 0.002, 0.38
    ds = length / n
    k = args.young * math.pi * r ** 4 / (4 * ds)
    contact = (f'friction="{args.friction} 0.005 0.0001" condim="3" solimp="0.9999 0.9999 0.001" '
               f'solref="0.002 1"')
    body = ""
    for i in range(n - 1, -1, -1):
        head = "<freejoint/>" if i == 0 else (f'<joint type="ball" stiffness="{k}" damping="{2 * k / 150}" '
                                              f'armature="{k / 150 ** 2}"/>')
        pos = f"0 0 {args.height}" if i == 0 else f"{ds} 0 0"
        body = (f'<body name="rod_{i}" pos="{pos}">{head}<geom type="capsule" fromto="0 0 0 {ds} 0 0" size="{r}" '
                f'mass="{0.02 * ds}" contype="1" conaffinity="2" {contact}/>{body}</body>')
    pad = (f'type="box" size="0.0125 0.004 0.0135" contype="2" conaffinity="1" mass="0.05" {contact}')
    return f"""<mujoco><option timestep="0.001" integrator="implicitfast" cone="elliptic" gravity="0 0 {-9.81 * args.gravity}"/>
<worldbody><geom type="plane" size="1 1 .1" contype="2" conaffinity="1" friction="0.6"/>
<body name="g" pos="0.05 0 {args.height}">
 <joint name="gx" type="slide" axis="1 0 0" armature="1" damping="50"/>
 <joint name="gz" type="slide" axis="0 0 1" armature="1" damping="50"/>
 <geom type="sphere" size="0.005" pos="0 0 0.05" mass="0.5" contype="0" conaffinity="0"/>
 <body name="f1" pos="0 0.01 0"><joint name="f1" type="slide" axis="0 1 0" armature="0.01" damping="5"/>
  <geom pos="0 0.004 0" {pad}/></body>
 <body name="f2" pos="0 -0.01 0"><joint name="f2" type="slide" axis="0 1 0" armature="0.01" damping="5"/>
  <geom pos="0 -0.004 0" {pad}/></body>
</body>{body}</worldbody>
<equality><connect body1="rod_0" body2="world" anchor="0 0 0" solref="0.002 1"/></equality>
<actuator><position joint="gx" kp="2000" kv="200"/><position joint="gz" kp="2000" kv="200"/>
 <motor joint="f1" ctrlrange="-50 50"/><motor joint="f2" ctrlrange="-50 50"/></actuator>
<contact><exclude body1="f1" body2="f2"/></contact></mujoco>"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--young", type=float, default=4e6, help="Young's modulus [Pa]")
    ap.add_argument("--segments", type=int, default=40)
    ap.add_argument("--speed", type=float, default=0.025, help="[m/s]")
    ap.add_argument("--grip", type=float, default=3.0, help="per pad [N]")
    ap.add_argument("--friction", type=float, default=0.35)
    ap.add_argument("--gravity", type=float, default=1.0, help="fraction of g")
    ap.add_argument("--height", type=float, default=0.10, help="pad centre and held end height [m]")
    ap.add_argument("--follow", type=float, default=0.0, help="follower gain [1/s] (0: none)")
    ap.add_argument("--floor", type=float, default=-1.0, help="lowest pad centre height [m]")
    ap.add_argument("--duration", type=float, default=12.0, help="sliding time [s]")
    args = ap.parse_args()
    m = mujoco.MjModel.from_xml_string(scene(args))
    d = mujoco.MjData(m)
    pads = {m.body("f1").id, m.body("f2").id}
    rod = [m.body(f"rod_{i}").id for i in range(args.segments)]
    gz = m.joint("gz").qposadr[0]
    z_cmd = 0.0

    def contact_offset() -> tuple[float, int]:
        zs = [c.pos[2] for c in d.contact[:d.ncon]
              if m.geom_bodyid[c.geom1] in pads or m.geom_bodyid[c.geom2] in pads]
        return (float(np.mean(zs)) - (args.height + d.qpos[gz]) if zs else 0.0), len(zs)

    for step in range(int((1.0 + args.duration) / 0.001)):
        t = step * 0.001
        if t > 1.0 and step % 4 == 0 and args.follow > 0:
            z_cmd = max(z_cmd + args.follow * contact_offset()[0] * 0.004, args.floor - args.height)
        d.ctrl[:] = (max(0.0, t - 1.0) * args.speed, z_cmd, -args.grip, args.grip)
        mujoco.mj_step(m, d)
        if step % 500 == 0 and t >= 1.0:
            p = d.xpos[rod]
            x_pad = 0.05 + d.qpos[m.joint("gx").qposadr[0]]
            i = int(np.argmin(np.abs(p[:, 0] - x_pad) + np.abs(p[:, 2] - args.height - d.qpos[gz])))
            dp = p[min(i + 1, len(rod) - 1)] - p[max(i - 1, 0)]
            offset, n = contact_offset()
            print(f"t={t - 1.0:5.1f} s  slid {x_pad - 0.05:.3f} m  angle {math.degrees(math.atan2(-dp[2], dp[0])):+5.1f} deg  "
                  f"contact offset {offset * 1e3:+6.1f} mm  pad height change {d.qpos[gz] * 1e3:+6.1f} mm  contacts {n}")


if __name__ == "__main__":
    main()
