"""``vitac bench ik``: dual-arm YuMi IK solve time, warm-started along a tracing trajectory and cold.

Warm: what the controller does every policy step (33 ms at 30 Hz). The right TCP, pointing
down, follows a trajectory in the tracing corridor whose targets are 1 to 13 mm apart (13 mm
= 400 mm/s for 33 ms, the paper's speed limit) with a few degrees of orientation wobble; the
left TCP holds the object end with 0 to 1 mm of jitter. Each dual-arm solve starts from the
previous solution. Cold: both arms solved from the ready posture to random pointing-down
targets in front of the robot (position box and +-0.3 rad tilt as the tests). Also timed:
forward kinematics of both TCPs and one arm's manipulability, and the capsule collision check
the controller runs on every solution before streaming it
(:mod:`vitac.runtime.kinematics.collision`, on the warm trajectory's solutions; in [us] and as
a fraction of the median warm solve; the numpy fallback as a baseline when coal is in use).

Baselines: pink + daqp (an established QP-based IK) on the same two-frame YuMi problem,
0.39 ms median, as stated in issue 2 (measured on this machine, not re-run here: pink is
not a dependency); and, measured in this run on the same warm trajectory, the damped
least-squares loop of Pinocchio's own IK example (``doc/b-examples/i-inverse-kinematics``:
fixed damping 1e-12, step 0.1 of the LM direction, integrated with ``pin.integrate``) with
our tolerances and no joint limits, solving the two arms' reduced models in turn.
"""
from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise, time_calls
from vitac.runtime.kinematics import YumiKinematics
from vitac.runtime.kinematics.collision import CollisionModel

__all__ = ["run", "tracing_trajectory"]

PINK_DAQP_MEDIAN_MS = 0.39


def _pose(p: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = pin.rpy.rpyToMatrix(*rpy)
    t[:3, 3] = p
    return t


def tracing_trajectory(kin: YumiKinematics, n: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``n`` dual-arm targets (arm -> (4, 4)) of a tracing motion: right steps 1-13 mm along -y."""
    rng = np.random.default_rng(seed)
    ready = kin.forward(kin.ready_posture())
    left0, right = ready["left"][:3, 3].copy(), ready["right"][:3, 3].copy()
    out, direction = [], -1.0
    for _ in range(n):
        step = rng.uniform(0.001, 0.013)
        heading = np.array([rng.normal(0, 0.15), direction, rng.normal(0, 0.15)])
        right = right + step * heading / np.linalg.norm(heading)
        right[0] = np.clip(right[0], 0.38, 0.47)
        right[2] = np.clip(right[2], 0.15, 0.25)
        if right[1] < -0.40 or right[1] > 0.0:                # turn round at the ends of the corridor
            direction = -direction
            right[1] = np.clip(right[1], -0.40, 0.0)
        left = left0 + rng.uniform(-0.001, 0.001, 3)
        out.append({"left": _pose(left, rng.normal(0, 0.01, 3)), "right": _pose(right, rng.normal(0, 0.05, 3))})
    return out


def _cold_targets(n: int, seed: int) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [{"left": _pose(np.array([rng.uniform(0.35, 0.5), rng.uniform(0.0, 0.2), rng.uniform(0.1, 0.3)]),
                           rng.uniform(-0.3, 0.3, 3)),
             "right": _pose(np.array([rng.uniform(0.35, 0.5), rng.uniform(-0.35, 0.0), rng.uniform(0.1, 0.3)]),
                            rng.uniform(-0.3, 0.3, 3))} for _ in range(n)]


def _pinocchio_example_ik(kin: YumiKinematics, targets: dict[str, np.ndarray], q: np.ndarray,
                          max_iterations: int = 1000) -> tuple[np.ndarray, int]:
    """Pinocchio's documented IK loop (baseline), one arm after the other; returns (q, iterations)."""
    q = q.copy()
    total = 0
    for arm, t in targets.items():
        m = kin.arm_chain(arm)
        target = pin.SE3(t[:3, :3].copy(), t[:3, 3].copy())
        qa = q[m.index]
        for i in range(max_iterations):
            pin.forwardKinematics(m.model, m.data, qa)
            t_err = pin.updateFramePlacement(m.model, m.data, m.frame_id).actInv(target)
            err = pin.log6(t_err).vector
            if np.linalg.norm(err[:3]) < kin.config.position_tolerance_m and \
                    np.linalg.norm(err[3:]) < kin.config.rotation_tolerance_rad:
                break
            j = pin.computeFrameJacobian(m.model, m.data, qa, m.frame_id, pin.LOCAL)
            j = -pin.Jlog6(t_err.inverse()) @ j
            v = -j.T @ np.linalg.solve(j @ j.T + 1e-12 * np.eye(6), err)
            qa = pin.integrate(m.model, qa, v * 0.1)
        total = max(total, i)
        q[m.index] = qa
    return q, total


def run(options: BenchOptions) -> BenchReport:
    """Time warm and cold dual-arm IK, FK and manipulability (module docstring)."""
    kin = YumiKinematics()
    n_warm, n_cold = options.n(5000, 500), options.n(1000, 100)
    report = BenchReport(bench="ik", config={
        "urdf": kin.urdf.name, "warm_solves": n_warm, "cold_solves": n_cold,
        "position_tolerance_m": kin.config.position_tolerance_m,
        "rotation_tolerance_rad": kin.config.rotation_tolerance_rad,
        "max_iterations": kin.config.max_iterations, "warm_step_mm": "1-13",
        "pinocchio": pin.__version__})

    warm_targets = tracing_trajectory(kin, n_warm + 200, seed=0)
    q = kin.ready_posture()
    for t in warm_targets[:200]:                              # warm-up, also walks onto the trajectory
        q = kin.solve_ik(t, q).q
    times, iters, ok, pos_err, solutions = [], [], 0, [], []
    for t in warm_targets[200:]:
        t0 = time.perf_counter()
        res = kin.solve_ik(t, q)
        times.append((time.perf_counter() - t0) * 1e3)
        iters.append(res.iterations)
        ok += res.success
        pos_err.append(res.position_error_m)
        q = res.q
        solutions.append(q)
    warm = summarise("dual_arm_warm_solve", times, "ms", iterations_median=float(np.median(iters)),
                     iterations_max=int(np.max(iters)))
    report.results.append(warm)
    report.results.append(figure("dual_arm_warm_success", 100.0 * ok / n_warm, "%"))
    report.results.append(figure("dual_arm_warm_position_error_p99", float(np.percentile(pos_err, 99)) * 1e3, "mm"))
    report.results.append(figure("warm_vs_pink_daqp", warm["median"] / PINK_DAQP_MEDIAN_MS, "x",
                                 note="our median / pink+daqp median (< 1 is faster)"))

    n_base = max(n_warm // 5, 10)
    q = kin.ready_posture()
    for t in warm_targets[:200]:
        q = kin.solve_ik({"right": t["right"]}, q).q
    single_times = []
    for t in warm_targets[200:]:
        t0 = time.perf_counter()
        q = kin.solve_ik({"right": t["right"]}, q).q
        single_times.append((time.perf_counter() - t0) * 1e3)
    q = kin.ready_posture()
    for t in warm_targets[:200]:
        q = kin.solve_ik(t, q).q
    times = []
    for t in warm_targets[200:200 + n_base]:
        t0 = time.perf_counter()
        q, _ = _pinocchio_example_ik(kin, t, q)
        times.append((time.perf_counter() - t0) * 1e3)
    report.results.append(summarise("right_arm_warm_solve", single_times, "ms"))
    base = summarise("pinocchio_example_dual_arm_warm_solve", times, "ms", source="measured in this run")
    report.baselines.append(base)
    report.results.append(figure("warm_vs_pinocchio_example", warm["median"] / base["median"], "x",
                                 note="our median / Pinocchio example loop median"))

    ready = kin.ready_posture()
    times, iters, ok = [], [], 0
    for t in _cold_targets(n_cold, seed=1):
        t0 = time.perf_counter()
        res = kin.solve_ik(t, ready)
        times.append((time.perf_counter() - t0) * 1e3)
        iters.append(res.iterations)
        ok += res.success
    report.results.append(summarise("dual_arm_cold_solve", times, "ms", iterations_median=float(np.median(iters)),
                                    iterations_max=int(np.max(iters))))
    report.results.append(figure("dual_arm_cold_success", 100.0 * ok / n_cold, "%"))

    n_small = options.n(5000, 500)
    report.results.append(summarise("forward_both_tcps", time_calls(lambda: kin.forward(ready), n_small), "ms"))
    report.results.append(summarise("manipulability_one_arm",
                                    time_calls(lambda: kin.manipulability(ready, "right"), n_small), "ms"))
    collision = CollisionModel(kin)
    for q_sol in solutions[:3]:                                # warm-up
        collision.check(q_sol)
    check_us = []
    for q_sol in solutions:
        t0 = time.perf_counter()
        collision.check(q_sol)
        check_us.append((time.perf_counter() - t0) * 1e6)
    check = summarise("collision_check", check_us, "us", pairs=len(collision.pairs), capsules=len(collision.names),
                      backend=collision.backend)
    if collision.backend != "numpy":                             # the portable fallback, for comparison
        fallback = CollisionModel(kin, backend="numpy")
        ref_us = []
        for q_sol in solutions[:max(len(solutions) // 5, 10)]:
            t0 = time.perf_counter()
            fallback.check(q_sol)
            ref_us.append((time.perf_counter() - t0) * 1e6)
        report.baselines.append(summarise("collision_check_numpy", ref_us, "us", source="measured in this run"))
    report.results.append(check)
    report.results.append(figure("collision_check_vs_warm_solve", check["median"] * 1e-3 / warm["median"], "x",
                                 note="collision check median / dual-arm warm solve median"))
    report.baselines.append({"name": "pink_daqp_dual_arm_solve", "unit": "ms", "median": PINK_DAQP_MEDIAN_MS,
                             "source": "issue 2 (measured on this machine)"})
    return report
