"""Slide the right pad of the MuJoCo scene straight along its own axes and watch the rod.

Reproduces the table "What loses the rod" in docs/simulator-mujoco.md (session 6):

    .venv/bin/python docs/experiments/mujoco_pinch_slide.py --du 0.025 --duration 2
    .venv/bin/python docs/experiments/mujoco_pinch_slide.py --du 0.025 --grip 9 --friction-scale 2.5

Every 0.2 s it prints the pad's travel in its own frame (u along the object, v toward the
fingertips) [mm], the truth's offset of the rod from the pad centre [mm] and the rod's angle in
the pad [deg], the arc length in the pinch [m] and whether the engine still counts it as held.
"""
from __future__ import annotations

import argparse

import numpy as np

from vitac.runtime.sim.expert_episode import _interpolate_and_step
from vitac.runtime.sim.mujoco.config import MujocoConfig
from vitac.runtime.sim.mujoco.env import MujocoEnvironment
from vitac.runtime.sim.objects import get_preset
from vitac.runtime.sim.sim_config import SimConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="cable")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--du", type=float, default=0.025, help="pad speed along u [m/s]")
    ap.add_argument("--dv", type=float, default=0.0, help="pad speed along v (toward the fingertips) [m/s]")
    ap.add_argument("--duration", type=float, default=2.0, help="[s]")
    ap.add_argument("--grip", type=float, default=3.0, help="grip force per pad [N]")
    ap.add_argument("--friction-scale", type=float, default=1.0, help="multiplies the preset's finger friction")
    ap.add_argument("--settle", type=float, default=0.3, help="settling time at reset [s]")
    args = ap.parse_args()
    preset = get_preset(args.object)
    preset = preset.model_copy(update={"friction": preset.friction * args.friction_scale})
    env = MujocoEnvironment(preset, args.seed, SimConfig(engine="mujoco"),
                            engine=MujocoConfig(grip_force_n=args.grip, settle_s=args.settle))
    kin, q = env.kinematics, env.q_start.copy()
    tcp0 = env.tcp_poses()["right"].copy()
    pad0 = tcp0 @ env.transform_pad_to_tcp
    rot = pad0[:3, :3]
    velocity = args.du * rot[:, 0] + args.dv * rot[:, 1]
    env.robot.command_grippers(np.zeros(2))
    for k in range(int(args.duration * 30)):
        t = (k + 1) / 30
        target = tcp0.copy()
        target[:3, 3] += velocity * t
        ik = kin.solve_ik({"right": target}, q)
        _interpolate_and_step(env, q, ik.q, t)
        q = ik.q
        if k % 6 == 5:
            tr = env.truth()
            moved = env._pad_to_world()[:3, 3] - pad0[:3, 3]
            print(f"t={t:.2f} s  pad u {moved @ rot[:, 0] * 1e3:+6.1f} v {moved @ rot[:, 1] * 1e3:+6.1f} mm  "
                  f"offset {tr.offset_m * 1e3:+6.2f} mm  angle {np.degrees(tr.angle_rad):+6.1f} deg  "
                  f"arc {tr.arc_length_m:.3f} m  held {tr.holding}")


if __name__ == "__main__":
    main()
