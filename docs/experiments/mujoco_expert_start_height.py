"""The MuJoCo expert on the rods with the held end ``p_0`` (the left TCP) at another height.

Session 7 traced most early rod drops to the descent from the tracing start (the right pad
starts on the object's line next to ``p_0``, 120 mm up) to the expert's 21 mm floor. This
runs the expert, without recording, on the demonstrations of ``vitac sim collect --seed 100``
(same episode seeds, preset lengths) with ``SimConfig.p0_m``'s height replaced, and prints
each outcome. docs/simulator-mujoco.md (session 8) has what it showed::

    .venv/bin/python docs/experiments/mujoco_expert_start_height.py --objects cable --height 0.07 --episodes 3
"""
from __future__ import annotations

import argparse

from vitac.runtime.sim.expert_episode import run_expert_episode
from vitac.runtime.sim.seeds import episode_seed
from vitac.runtime.sim.sim_config import sim_config_for


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--objects", default="cable,shoelace", help="comma-separated 1D presets")
    p.add_argument("--height", type=float, required=True, help="height of p_0 above the table [m] (SimConfig.p0_m has 0.12)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per object (indices 0..n-1)")
    p.add_argument("--seed", type=int, default=100, help="the collection's base seed (default 100)")
    args = p.parse_args()
    base = sim_config_for(96, None)
    config = base.model_copy(update={"engine": "mujoco", "p0_m": (base.p0_m[0], base.p0_m[1], args.height)})
    for obj in args.objects.split(","):
        for i in range(args.episodes):
            t = run_expert_episode(obj, episode_seed(args.seed, obj, i), config=config, record_top=False).trial.to_dict()
            print(f"{obj} p0 z {args.height:.3f} m, episode {i}: {t['outcome']}, completion {t['completion_ratio']:.3f}, "
                  f"{t['duration_s']:.1f} s {t.get('reason', '')}", flush=True)


if __name__ == "__main__":
    main()
