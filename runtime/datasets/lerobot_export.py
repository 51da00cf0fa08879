"""Episode files -> a LeRobotDataset v3.0 directory (``vitac dataset export --format lerobot``).

The layout is :mod:`~vitac.runtime.datasets.lerobot_schema` (facts from lerobot 0.4.4), the
field mapping :mod:`~vitac.runtime.datasets.lerobot_features`, the videos
:mod:`~vitac.runtime.datasets.video`, the statistics :mod:`~vitac.runtime.datasets.lerobot_stats`.
As LeRobot records: episodes go back to back into ``data/chunk-000/file-000.parquet`` and one
MP4 per camera until a file reaches ``data_files_size_in_mb`` / ``video_files_size_in_mb``
(then the next file index, ``chunks_size`` files per chunk).

The whole dataset is written to ``<OUT>.partial`` and renamed to ``OUT`` when complete and
checked (:func:`~vitac.runtime.datasets.lerobot_schema.check_dataset`): a crash never leaves
a half dataset under the final name.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vitac.runtime.datasets import lerobot_stats as st
from vitac.runtime.datasets.lerobot_features import (CAMERA_FEATURES, COLUMNS, VITAC_EPISODES_JSON, VITAC_FORMAT,
                                                     build_features, columns_of, episode_columns, reference_png,
                                                     task_of)
from vitac.runtime.datasets.lerobot_schema import (CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILES_SIZE_IN_MB, DATA_PATH,
                                                   EPISODES_PATH, INFO_PATH, STATS_PATH, TASKS_PATH,
                                                   VIDEO_FILES_SIZE_IN_MB, VIDEO_PATH, LeRobotFormatError, arrow_type,
                                                   check_dataset, chunk_file, next_chunk_file, require_pyarrow)
from vitac.runtime.datasets.video import ENCODERS, VideoWriter
from vitac.runtime.episode.codec import as_codec
from vitac.runtime.episode.maintenance import list_episodes
from vitac.runtime.episode.reader import Episode
from vitac.runtime.errors import EpisodeError, InputError

__all__ = ["ExportOptions", "ExportReport", "export_lerobot", "tasks_table"]

_MB = 1024 * 1024


@dataclass
class ExportOptions:
    """How to export.

    Attributes:
        vcodec: ``libsvtav1`` (AV1, LeRobot's default) or ``h264``.
        crf_top, crf_tactile: constant rate factor per camera (LeRobot's default 30; lower =
            closer to the recorded frames, larger files).
        gop: key-frame interval [frames] (LeRobot's 2).
        overwrite: replace an existing ``OUT``.
        data_files_size_in_mb, video_files_size_in_mb, chunks_size: LeRobot's file limits.
    """

    vcodec: str = "libsvtav1"
    crf_top: int = 30
    crf_tactile: int = 30
    gop: int = 2
    overwrite: bool = False
    data_files_size_in_mb: float = DATA_FILES_SIZE_IN_MB
    video_files_size_in_mb: float = VIDEO_FILES_SIZE_IN_MB
    chunks_size: int = CHUNKS_SIZE


@dataclass
class ExportReport:
    """What an export wrote: ``out``, episode and frame counts, the features, what was left out, time [s]."""

    out: Path
    episodes: int
    frames: int
    features: list[str]
    left_out: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), "episodes": self.episodes, "frames": self.frames, "features": self.features,
                "left_out": self.left_out, "seconds": round(self.seconds, 3)}


def tasks_table(pa: Any, tasks: list[str]) -> Any:
    """``meta/tasks.parquet`` as pandas writes it: ``task_index`` and the task strings as the frame's index."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                     "metadata": None},
                    {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                     "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.large_string())],
                       metadata={b"pandas": json.dumps(pandas_meta).encode()})
    return pa.Table.from_pydict({"task_index": list(range(len(tasks))), "__index_level_0__": tasks}, schema=schema)


def _episode_paths(source: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(source, (str, Path)):
        p = Path(source)
        paths = list_episodes(p) if p.is_dir() else [p]
    else:
        paths = [Path(p) for p in source]
    if not paths:
        raise EpisodeError(Path(str(source)), "holds no episode files (*.hdf5)")
    return paths


class _Exporter:
    """The state of one export: open parquet/video writers, indices, per-episode rows."""

    def __init__(self, pa: Any, root: Path, options: ExportOptions, fps: int, features: dict[str, dict[str, Any]]):
        self.pa, self.root, self.o, self.fps, self.features = pa, root, options, fps, features
        self.schema = pa.schema([(k, arrow_type(ft)) for k, ft in features.items() if ft["dtype"] != "video"])
        self.data_file = (0, 0)
        self.data_writer: Any = None
        self.data_bytes = 0
        self.videos: dict[str, dict[str, Any]] = {cam: {"file": (0, 0), "writer": None} for cam in CAMERA_FEATURES}
        self.total = 0
        self.episode_rows: list[dict[str, Any]] = []
        self.episode_stats: list[dict[str, dict[str, np.ndarray]]] = []

    # ------------------------------------------------------------------ data parquet
    def _write_data(self, columns: dict[str, np.ndarray]) -> tuple[int, int]:
        pa = self.pa
        limit = self.o.data_files_size_in_mb * _MB
        if self.data_writer is not None and self.data_bytes >= limit:
            self.data_writer.close()
            self.data_writer, self.data_bytes = None, 0
            self.data_file = next_chunk_file(*self.data_file, self.o.chunks_size)
        if self.data_writer is None:
            path = self.root / chunk_file(DATA_PATH, *self.data_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.data_writer = pa.parquet.ParquetWriter(path, self.schema, compression="snappy", use_dictionary=True)
        arrays = []
        for f in self.schema:
            a = columns[f.name]
            if pa.types.is_fixed_size_list(f.type):
                arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), f.type.value_type),
                                                                type=f.type))
            else:
                arrays.append(pa.array(a.reshape(-1), f.type))
        table = pa.Table.from_arrays(arrays, schema=self.schema)
        self.data_writer.write_table(table)
        self.data_bytes += table.nbytes
        return self.data_file

    # ------------------------------------------------------------------ videos
    def _video(self, cam: str, size: tuple[int, int]) -> dict[str, Any]:
        v = self.videos[cam]
        if v["writer"] is not None and v["writer"].bytes_written >= self.o.video_files_size_in_mb * _MB:
            v["writer"].close()
            v["writer"] = None
            v["file"] = next_chunk_file(*v["file"], self.o.chunks_size)
        if v["writer"] is None:
            path = self.root / chunk_file(VIDEO_PATH, *v["file"], video_key=CAMERA_FEATURES[cam])
            path.parent.mkdir(parents=True, exist_ok=True)
            crf = self.o.crf_top if cam == "top" else self.o.crf_tactile
            v["writer"] = VideoWriter(path, self.fps, size[1], size[0], vcodec=self.o.vcodec, crf=crf,
                                      gop=self.o.gop)
        return v

    def add(self, ep: Episode, index: int, task_index: int, columns: list[Any]) -> None:
        """Append one episode: its rows, its frames to each camera's video, its metadata row."""
        n = len(ep)
        data = episode_columns(ep, columns)
        frame_index = np.arange(n, dtype=np.int64)
        data.update({"timestamp": (frame_index / self.fps).astype(np.float32), "frame_index": frame_index,
                     "episode_index": np.full(n, index, np.int64),
                     "index": np.arange(self.total, self.total + n, dtype=np.int64),
                     "task_index": np.full(n, task_index, np.int64)})
        data_file = self._write_data(data)
        stats = {k: st.feature_stats(a) for k, a in data.items()}
        row: dict[str, Any] = {"episode_index": index, "tasks": [task_of(ep.meta)], "length": n,
                               "data/chunk_index": data_file[0], "data/file_index": data_file[1],
                               "dataset_from_index": self.total, "dataset_to_index": self.total + n}
        sampled = set(st.sample_frame_indices(n))
        for cam, key in CAMERA_FEATURES.items():
            v = self._video(cam, ep.image_size(cam))
            start = v["writer"].n_frames
            frames = []
            for i in range(n):
                img = ep.image(cam, i)
                v["writer"].write(img)
                if i in sampled:
                    frames.append(st.downsample(img))
            stats[key] = st.image_stats(np.stack(frames))
            row.update({f"videos/{key}/chunk_index": v["file"][0], f"videos/{key}/file_index": v["file"][1],
                        f"videos/{key}/from_timestamp": start / self.fps,
                        f"videos/{key}/to_timestamp": (start + n) / self.fps})
        ordered = {k: stats[k] for k in self.features}
        for key, s in ordered.items():
            row.update({f"stats/{key}/{name}": np.asarray(val).tolist() for name, val in s.items()})
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        self.episode_rows.append(row)
        self.episode_stats.append(ordered)
        self.total += n

    def close(self) -> None:
        if self.data_writer is not None:
            self.data_writer.close()
        for v in self.videos.values():
            if v["writer"] is not None:
                v["writer"].close()


def _survey(paths: list[Path]) -> dict[str, Any]:
    """Open every episode once: the properties all must share, the optional columns all have."""
    first: dict[str, Any] | None = None
    heads = []
    for p in paths:
        with Episode.open(p) as ep:
            if len(ep) == 0:
                raise EpisodeError(p, "has no frames: nothing to export")
            props = {"fps": ep.meta.fps, "state_space": ep.meta.state_space,
                     "sizes": {c: ep.image_size(c) for c in CAMERA_FEATURES}}
            if first is None:
                first = props
            for k, v in props.items():
                if v != first[k]:
                    raise InputError(f"{p}: {k}", f"{first[k]!r} (as {paths[0].name})", repr(v))
            heads.append(ep)
    fps = float(first["fps"])
    if abs(fps - round(fps)) > 1e-9:
        raise InputError(f"{paths[0]}: fps", "an integer rate [Hz] (LeRobot's info.json fps is an int)", repr(fps))
    for cam, (h, w) in first["sizes"].items():
        if h % 2 or w % 2:
            raise InputError(f"{paths[0]}: {cam} image size", "even height and width (yuv420p video)", f"{w}x{h} px")
    return {**first, "fps": int(round(fps)), "columns": columns_of(heads)}


def export_lerobot(source: str | Path | Sequence[str | Path], out: str | Path,
                   options: ExportOptions | None = None) -> ExportReport:
    """Export episode files (a directory of them, or a list) as a LeRobotDataset v3.0 at ``out``.

    Raises:
        EpisodeError: no episodes, or one cannot be read.
        InputError: the episodes disagree on fps, state space or image sizes, or a size is odd.
        LeRobotFormatError: ``out`` exists (without ``overwrite``), pyarrow/PyAV are missing,
            or the written dataset fails its own schema check.
    """
    t0 = time.perf_counter()
    o = options if options is not None else ExportOptions()
    if o.vcodec not in ENCODERS:
        raise InputError("vcodec", f"one of {sorted(ENCODERS)}", repr(o.vcodec))
    pa = require_pyarrow()
    out = Path(out)
    if out.exists() and not o.overwrite:
        raise LeRobotFormatError(out, "output", "a path that does not exist (or --overwrite)", "it exists")
    paths = _episode_paths(source)
    survey = _survey(paths)
    columns = survey["columns"]
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        report = _write(pa, tmp, paths, survey, o)
        check_dataset(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        old = out.with_name(out.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
    report.out = out
    report.left_out = [f"{c.feature} (not every episode has {c.source})" for c in COLUMNS
                       if c not in columns] + ["/sim and /predictions (simulator truth, policy outputs)"]
    report.seconds = time.perf_counter() - t0
    return report


def _write(pa: Any, root: Path, paths: list[Path], survey: dict[str, Any], o: ExportOptions) -> ExportReport:
    fps, columns = survey["fps"], survey["columns"]
    codec_name = {"libsvtav1": "av1", "h264": "h264"}[o.vcodec]
    video_info = {cam: {"video.height": h, "video.width": w, "video.codec": codec_name, "video.pix_fmt": "yuv420p",
                        "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}
                  for cam, (h, w) in survey["sizes"].items()}
    features = build_features(columns, survey["state_space"], survey["sizes"], video_info)
    ex = _Exporter(pa, root, o, fps, features)
    tasks: list[str] = []
    vitac_eps: list[dict[str, Any]] = []
    robot = None
    try:
        for i, p in enumerate(paths):
            with Episode.open(p) as ep:
                robot = robot or ep.meta.robot
                task = task_of(ep.meta)
                if task not in tasks:
                    tasks.append(task)
                ex.add(ep, i, tasks.index(task), columns)
                ref = None
                if ep.tactile_reference is not None:
                    ref = reference_png(i)
                    (root / ref).parent.mkdir(parents=True, exist_ok=True)
                    (root / ref).write_bytes(as_codec("png", "tactile_reference").encode(ep.tactile_reference)
                                             .tobytes())
                vitac_eps.append({"episode_index": i, "source": p.name, "meta": ep.meta.model_dump(mode="json"),
                                  "outcome": ep.outcome, "events": ep.events,
                                  "labels_info": ep.labels.info if ep.labels is not None else None,
                                  "tactile_reference": ref,
                                  "image_codecs": {c: ep.image_codec(c) for c in CAMERA_FEATURES}})
    finally:
        ex.close()
    ep_path = root / chunk_file(EPISODES_PATH, 0, 0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    pa.parquet.write_table(pa.Table.from_pylist(ex.episode_rows), ep_path, compression="snappy")
    pa.parquet.write_table(tasks_table(pa, tasks), root / TASKS_PATH)
    n_eps = len(paths)
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot, "total_episodes": n_eps,
            "total_frames": ex.total, "total_tasks": len(tasks), "chunks_size": o.chunks_size,
            "data_files_size_in_mb": o.data_files_size_in_mb, "video_files_size_in_mb": o.video_files_size_in_mb,
            "fps": fps, "splits": {"train": f"0:{n_eps}"}, "data_path": DATA_PATH, "video_path": VIDEO_PATH,
            "features": features}
    (root / INFO_PATH).write_text(json.dumps(info, indent=4))
    (root / STATS_PATH).write_text(json.dumps(st.to_json(st.aggregate_stats(ex.episode_stats)), indent=4))
    (root / VITAC_EPISODES_JSON).parent.mkdir(parents=True, exist_ok=True)
    (root / VITAC_EPISODES_JSON).write_text(json.dumps({"format": VITAC_FORMAT, "episodes": vitac_eps},
                                                       default=_json_default, indent=1))
    return ExportReport(out=root, episodes=n_eps, frames=ex.total, features=list(features))


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")
