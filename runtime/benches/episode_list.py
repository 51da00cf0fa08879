"""The episode list with many episodes: what ``GET /v1/episodes`` and ``vitac episode list`` cost.

``python -m vitac.runtime.benches.episode_list [--episodes N]``; :func:`run` is the
``vitac bench`` entry point and :func:`measure_episode_list` returns the figures. A
directory of ``N`` (default 1,000) copies of one 30-frame episode is listed through its
index (:func:`vitac.runtime.episode.index.list_index`):

- ``episode_list_cold``: no index yet, every file opened once (numeric checksums checked);
- ``episode_list_warm``: the index is up to date (one ``stat`` per file, no file opened):
  what every poll of the dashboard costs;
- ``episode_list_one_new``: one file was added since the last listing (one file opened).

``open_every_file_s`` (a baseline) is the open-and-read of each file once, the floor of any
listing that opens files; the listing before the index opened each file twice.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise, time_calls
from vitac.runtime.episode.index import INDEX_NAME, list_index
from vitac.runtime.episode.reader import Episode
from vitac.runtime.episode.schema import EpisodeMeta
from vitac.runtime.episode.writer import EpisodeWriter

__all__ = ["make_episodes", "measure_episode_list", "run"]

FRAMES = 30


def make_episodes(directory: Path, n: int, frames: int = FRAMES) -> list[Path]:
    """``n`` episode files in ``directory``: one written, the others copies of it."""
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    ee = np.array([0.3, 0, 0.2, 1, 0, 0, 0, 0.3, 0.1, 0.2, 1, 0, 0, 0.0])
    state = np.concatenate([ee, [0.0, 0.0]])
    first = directory / "ep_00000.hdf5"
    with EpisodeWriter(first, EpisodeMeta(sim=True, object="cable", object_kind="1d"), top="raw",
                       tactile="raw") as w:
        for _ in range(frames):
            w.append(top=img, tactile=img, ee_pose=ee, joint_positions=np.zeros(14), gripper=np.zeros(2),
                     qpos=state, action=state)
        w.set_outcome({"outcome": "success", "completion_ratio": 1.0})
    paths = [first]
    for k in range(1, n):
        p = directory / f"ep_{k:05d}.hdf5"
        shutil.copyfile(first, p)
        paths.append(p)
    return paths


def measure_episode_list(n: int = 1000, repeats: int = 20, directory: Path | None = None) -> dict[str, list[float]]:
    """Listing latencies [ms] of a directory of ``n`` episodes (module docstring)."""
    with tempfile.TemporaryDirectory(prefix="vitac-bench-list-", dir=directory) as tmp:
        d = Path(tmp)
        paths = make_episodes(d, n)
        t0 = time.perf_counter()
        for p in paths:
            Episode.open(p).close()
        open_every = (time.perf_counter() - t0) * 1e3
        cold = []
        for _ in range(max(1, min(3, repeats // 5))):
            (d / INDEX_NAME).unlink(missing_ok=True)
            t0 = time.perf_counter()
            entries = list_index(d)
            cold.append((time.perf_counter() - t0) * 1e3)
            assert len(entries) == n and all(e.error is None for e in entries)
        warm = time_calls(lambda: list_index(d), repeats, warmup=1)
        one_new = []
        for k in range(max(1, repeats // 4)):
            shutil.copyfile(paths[0], d / f"new_{k:03d}.hdf5")
            t0 = time.perf_counter()
            list_index(d)
            one_new.append((time.perf_counter() - t0) * 1e3)
        return {"cold": cold, "warm": warm, "one_new": one_new, "open_every_file": [open_every]}


def run(options: BenchOptions) -> BenchReport:
    """``vitac bench``: the episode list's latency with 1,000 episodes (200 with ``--quick``)."""
    n = 200 if options.quick else 1000
    m = measure_episode_list(n, options.n(20, 5))
    report = BenchReport("episode_list", config={"episodes": n, "frames_per_episode": FRAMES,
                                                 "issue_16_before_s": "2.4 s for 34 files (opened twice each)"})
    report.results.append(summarise(f"episode_list_warm_{n}", m["warm"], "ms"))
    report.results.append(summarise(f"episode_list_one_new_{n}", m["one_new"], "ms"))
    report.results.append(summarise(f"episode_list_cold_{n}", m["cold"], "ms"))
    report.baselines.append(figure(f"open_every_file_once_{n}", m["open_every_file"][0], "ms",
                                   source="each file opened once, as a listing without an index must"))
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    m = measure_episode_list(args.episodes, args.repeats)
    for key, samples in m.items():
        print(f"{key:<16} median {np.median(samples):9.1f} ms  (n={len(samples)})")


if __name__ == "__main__":
    main()
