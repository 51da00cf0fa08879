"""Simulated episodes in parallel worker processes: the episodes-per-hour figure of ``vitac bench sim``.

Collecting demonstrations is embarrassingly parallel: one simulator per core, each in its
own process. :func:`parallel_episodes` starts ``workers`` processes (``multiprocessing``
``spawn``, each limited to one thread: ``OMP/OPENBLAS/MKL_NUM_THREADS``, Mesa's
``LP_NUM_THREADS`` and OpenCV's pool set to 1), and for each :class:`ParallelJob` (an
engine and an object) every worker builds its environment, warms it up, waits at a barrier
so all start together, then runs ``episodes_per_worker`` scripted episodes
(:func:`vitac.runtime.benches.sim_scripted.scripted_episode`, both cameras read at 30 Hz), each from
a fresh seed. The throughput is

    episodes/h = workers * episodes_per_worker * 3600 / makespan,

with the makespan [s] the longest worker's wall time from the barrier to its last episode's
end: each episode's ``reset`` (new layout, IK, the MuJoCo engine's settling) counts, process
start-up, imports and scene compilation do not (paid once per collection run, not per
episode).
"""
from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import os
import queue as queue_lib
import time
from collections.abc import Iterator, Sequence

from vitac.runtime.benches.sim_scripted import make_environment, scripted_episode
from vitac.runtime.errors import SimError

__all__ = ["ParallelJob", "ParallelResult", "parallel_episodes", "SINGLE_THREAD_ENV"]

#: environment of a worker process: one thread for BLAS/OpenMP and Mesa's llvmpipe renderer.
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     "LP_NUM_THREADS": "1"}
#: the longest a worker may take to start, build and warm up, or run its episodes [s].
WORKER_TIMEOUT_S = 600.0


@dataclasses.dataclass(frozen=True)
class ParallelJob:
    """One engine and object to run in every worker.

    Attributes:
        engine: ``geometric`` or ``mujoco`` (``SimConfig.engine``).
        object_name: object preset (``cable``, ``towel``...).
        size_px: both cameras' image side [px] (top ``size x size``, tactile ``size x size``).
    """

    engine: str
    object_name: str
    size_px: int = 96


@dataclasses.dataclass(frozen=True)
class ParallelResult:
    """What the workers measured for one :class:`ParallelJob`.

    Attributes:
        job: the job.
        episode_wall_s: wall time of each episode's scripted motion [s] (all workers; no reset).
        makespan_s: the longest worker's wall time over its resets and episodes [s].
        episodes: episodes run in all.
        episode_s: sim duration of each episode [s].
        workers: number of worker processes.
    """

    job: ParallelJob
    episode_wall_s: tuple[float, ...]
    makespan_s: float
    episodes: int
    episode_s: float
    workers: int

    @property
    def episodes_per_hour(self) -> float:
        """``episodes * 3600 / makespan`` [1/h]."""
        return self.episodes * 3600.0 / self.makespan_s


@contextlib.contextmanager
def _single_thread_environ() -> Iterator[None]:
    """Set :data:`SINGLE_THREAD_ENV` for the processes started inside; restore ours after."""
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker(rank: int, jobs: Sequence[ParallelJob], episodes: int, duration_s: float,
            barrier, results) -> None:  # pragma: no cover - runs in a spawned process
    """Worker ``rank``: for each job build, warm up, meet the others, run ``episodes`` episodes; put the walls."""
    try:
        import cv2

        cv2.setNumThreads(1)

        kinematics = None
        for j, job in enumerate(jobs):
            env = make_environment(job.engine, job.object_name, job.size_px, seed=rank * 1000, kinematics=kinematics)
            kinematics = env.kinematics
            scripted_episode(env, 0.2, render=True)  # warm-up: renderers, caches
            barrier.wait(WORKER_TIMEOUT_S)
            walls = []
            t_start = time.perf_counter()
            for k in range(episodes):
                env.reset(rank * 1000 + 1 + k)
                walls.append(scripted_episode(env, duration_s, render=True).wall_s)
            results.put(("ok", j, rank, walls, time.perf_counter() - t_start))
            barrier.wait(WORKER_TIMEOUT_S)  # the next job starts together too
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises
        barrier.abort()
        results.put(("error", -1, rank, f"{type(exc).__name__}: {exc}", 0.0))


def parallel_episodes(jobs: Sequence[ParallelJob], episodes_per_worker: int, duration_s: float,
                      workers: int = 2) -> list[ParallelResult]:
    """Run every job's episodes in ``workers`` spawned processes at once; one result per job.

    Args:
        jobs: engines and objects, run one after another (all workers on the same job).
        episodes_per_worker: episodes each worker runs per job.
        duration_s: sim duration of each episode [s].
        workers: worker processes (one per core).

    Raises:
        SimError: a worker failed (its error, named) or did not answer within
            :data:`WORKER_TIMEOUT_S`.
    """
    if workers < 1 or episodes_per_worker < 1 or not duration_s > 0:
        raise SimError(f"parallel episodes need workers >= 1, episodes >= 1 and duration > 0 s "
                       f"(got {workers}, {episodes_per_worker}, {duration_s})")
    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(workers), ctx.Queue()
    with _single_thread_environ():
        procs = [ctx.Process(target=_worker, args=(r, list(jobs), episodes_per_worker, duration_s, barrier, results),
                             daemon=True) for r in range(workers)]
        for p in procs:
            p.start()
    walls: dict[int, list[float]] = {j: [] for j in range(len(jobs))}
    spans: dict[int, list[float]] = {j: [] for j in range(len(jobs))}
    try:
        for _ in range(workers * len(jobs)):
            try:
                kind, j, rank, payload, span = results.get(timeout=WORKER_TIMEOUT_S)
            except queue_lib.Empty:
                raise SimError(f"a parallel sim worker did not answer within {WORKER_TIMEOUT_S:.0f} s") from None
            if kind == "error":
                raise SimError(f"parallel sim worker {rank} failed: {payload}")
            walls[j] += payload
            spans[j].append(span)
    finally:
        for p in procs:
            p.join(timeout=10.0)
            if p.is_alive():
                p.terminate()
                p.join(timeout=5.0)
    return [ParallelResult(job=job, episode_wall_s=tuple(walls[j]), makespan_s=max(spans[j]),
                           episodes=workers * episodes_per_worker, episode_s=float(duration_s), workers=workers)
            for j, job in enumerate(jobs)]
