"""The LeRobotDataset v3.0 layout as facts, and a checker of a dataset directory against them.

Every fact below comes from LeRobot's own source, **lerobot 0.4.4** (PyPI wheel,
``CODEBASE_VERSION = "v3.0"``), and was confirmed on a dataset written by that version's
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` (datasets 4.8.5, pyarrow 26):

- ``lerobot/datasets/utils.py``: the path templates (``INFO_PATH``, ``STATS_PATH``,
  ``DEFAULT_TASKS_PATH``, ``DEFAULT_EPISODES_PATH``, ``DEFAULT_DATA_PATH``,
  ``DEFAULT_VIDEO_PATH``, ``CHUNK_FILE_PATTERN``), ``DEFAULT_FEATURES`` (``timestamp``
  float32, ``frame_index``/``episode_index``/``index``/``task_index`` int64, all shape (1,)),
  ``DEFAULT_CHUNK_SIZE`` 1000, ``DEFAULT_DATA_FILE_SIZE_IN_MB`` 100,
  ``DEFAULT_VIDEO_FILE_SIZE_IN_MB`` 200, ``create_empty_dataset_info`` (the ``info.json``
  keys), ``get_hf_features_from_features`` (shape (1,) -> a scalar column, shape (n,) -> a
  fixed-size list of n), ``_validate_feature_names`` (no ``/`` in a feature name),
  ``hw_to_dataset_features`` (camera names ``["height", "width", "channels"]``).
- ``lerobot/datasets/lerobot_dataset.py``: ``LeRobotDatasetMetadata.save_episode`` /
  ``_save_episode_metadata`` and ``LeRobotDataset._save_episode_data`` /
  ``_save_episode_video`` (the episode metadata columns: ``episode_index``, ``tasks``,
  ``length``, ``data/chunk_index``, ``data/file_index``, ``dataset_from_index``,
  ``dataset_to_index``, ``videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp}``,
  ``stats/<feature>/<stat>``, ``meta/episodes/{chunk_index,file_index}``; several episodes
  share one mp4 back to back, an episode's frames starting at ``from_timestamp`` [s]);
  ``splits = {"train": "0:<total_episodes>"}``; ``tasks.parquet`` is a pandas frame indexed by
  the task string with one column ``task_index``.
- ``lerobot/datasets/video_utils.py``: ``encode_video_frames`` defaults (``libsvtav1``,
  ``yuv420p``, GOP ``g=2``, ``crf=30``, SVT preset 12) and ``get_video_info`` (the
  ``video.*`` keys of a video feature's ``info``: codec canonical name ``av1``/``h264``,
  ``video.fps`` the integer stream rate, ``has_audio``); frames are looked up by
  ``from_timestamp + timestamp`` within ``tolerance_s`` (1e-4 s by default).
- ``lerobot/datasets/compute_stats.py``: the statistics ``min max mean std count q01 q10
  q50 q90 q99`` (``DEFAULT_QUANTILES``), image/video statistics per channel of shape
  (3, 1, 1) scaled to [0, 1], ``count`` of shape (1,).

:func:`check_dataset` checks a directory against these facts and returns what it read.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vitac.runtime.datasets.lerobot_error import LeRobotFormatError, require_pyarrow

__all__ = ["LeRobotFormatError", "DatasetCheck", "check_dataset", "arrow_type", "chunk_file", "next_chunk_file",
           "require_pyarrow", "CODEBASE_VERSION", "INFO_PATH", "STATS_PATH", "TASKS_PATH", "EPISODES_PATH",
           "DATA_PATH", "VIDEO_PATH", "DEFAULT_FEATURES", "STAT_KEYS", "QUANTILES", "CHUNKS_SIZE",
           "DATA_FILES_SIZE_IN_MB", "VIDEO_FILES_SIZE_IN_MB", "INFO_KEYS", "VIDEO_INFO_KEYS", "CAMERA_NAMES",
           "EPISODE_COLUMNS", "VIDEO_CODECS"]

CODEBASE_VERSION = "v3.0"
CHUNK_FILE_PATTERN = "chunk-{chunk_index:03d}/file-{file_index:03d}"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE_PATTERN + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE_PATTERN + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE_PATTERN + ".mp4"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
STAT_KEYS = ("min", "max", "mean", "std", "count") + tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
INFO_KEYS = ("codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
             "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
             "features")
VIDEO_INFO_KEYS = ("video.height", "video.width", "video.codec", "video.pix_fmt", "video.is_depth_map",
                   "video.fps", "video.channels", "has_audio")
CAMERA_NAMES = ["height", "width", "channels"]
#: Episode-metadata columns besides ``videos/<key>/...`` and ``stats/...``.
EPISODE_COLUMNS = ("episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                   "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index")
#: Stream codec canonical name (``get_video_info``) -> the encoder LeRobot names for it.
VIDEO_CODECS = {"av1": "libsvtav1", "h264": "h264", "hevc": "hevc"}
_NUMERIC = {"float32", "float64", "int64", "int32", "int16", "int8", "uint8", "bool"}
#: Other dtypes a LeRobot dataset may hold (PNG frames in parquet, language); read past on import.
_OTHER = {"image", "string"}


def chunk_file(template: str, chunk_index: int, file_index: int, **keys: Any) -> str:
    """A relative file path from a LeRobot template (``DATA_PATH``, ``VIDEO_PATH``...)."""
    return template.format(chunk_index=chunk_index, file_index=file_index, **keys)


def next_chunk_file(chunk_index: int, file_index: int, chunks_size: int = CHUNKS_SIZE) -> tuple[int, int]:
    """The (chunk, file) after this one: ``chunks_size`` files per chunk (``update_chunk_file_indices``)."""
    return (chunk_index + 1, 0) if file_index == chunks_size - 1 else (chunk_index, file_index + 1)


def arrow_type(feature: dict[str, Any]) -> Any:
    """The arrow type of a non-video feature's parquet column: a scalar for shape (1,), else a fixed-size list."""
    pa = require_pyarrow()
    scalar = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "int32": pa.int32(),
              "int16": pa.int16(), "int8": pa.int8(), "uint8": pa.uint8(), "bool": pa.bool_()}[feature["dtype"]]
    shape = list(feature["shape"])
    if shape == [1]:
        return scalar
    return pa.list_(pa.field("element", scalar), shape[0])


@dataclass
class DatasetCheck:
    """What :func:`check_dataset` read from a valid dataset.

    Attributes:
        root: the dataset directory. info: ``meta/info.json``. stats: ``meta/stats.json``.
        tasks: task_index -> task string. episodes: one dict per episode (the metadata columns,
            ``stats/...`` left out), in ``episode_index`` order. video_keys: the video features.
        videos: relative video path -> its stream info (``get_video_info`` keys).
    """

    root: Path
    info: dict[str, Any]
    stats: dict[str, Any]
    tasks: dict[int, str]
    episodes: list[dict[str, Any]]
    video_keys: list[str]
    videos: dict[str, dict[str, Any]] = field(default_factory=dict)


def _fail(path: Path, what: str, expected: str, actual: Any) -> None:
    raise LeRobotFormatError(path, what, expected, actual if isinstance(actual, str) else repr(actual))


def _load_json(path: Path) -> Any:
    if not path.is_file():
        _fail(path, "file", "present", "missing")
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        _fail(path, "contents", "JSON", f"invalid ({exc})")


def _check_features(path: Path, features: Any, strict: bool) -> list[str]:
    if not isinstance(features, dict):
        _fail(path, "features", "a dict", type(features).__name__)
    for key, spec in DEFAULT_FEATURES.items():
        got = features.get(key)
        if got is None or got.get("dtype") != spec["dtype"] or list(got.get("shape", [])) != spec["shape"]:
            _fail(path, f"features.{key}", f"dtype {spec['dtype']} shape {spec['shape']}", got)
    video_keys = []
    for key, ft in features.items():
        if "/" in key:
            _fail(path, f"features.{key}", "a name without '/'", key)
        if not isinstance(ft, dict) or not {"dtype", "shape", "names"} <= set(ft):
            _fail(path, f"features.{key}", "a dict with dtype, shape, names", ft)
        shape = ft["shape"]
        if not isinstance(shape, list) or not shape or not all(isinstance(s, int) and s > 0 for s in shape):
            _fail(path, f"features.{key}.shape", "a list of positive ints", shape)
        if ft["dtype"] == "video":
            video_keys.append(key)
            if len(shape) != 3 or shape[2] != 3 or ft["names"] != CAMERA_NAMES:
                _fail(path, f"features.{key}", f"shape [H, W, 3], names {CAMERA_NAMES}", ft)
            missing = [k for k in VIDEO_INFO_KEYS if k not in ft.get("info", {})]
            if missing:
                _fail(path, f"features.{key}.info", f"keys {list(VIDEO_INFO_KEYS)}", f"missing {missing}")
        elif ft["dtype"] in _OTHER:
            continue
        elif ft["dtype"] not in _NUMERIC:
            _fail(path, f"features.{key}.dtype", f"video, image, string or one of {sorted(_NUMERIC)}", ft["dtype"])
        elif not strict:
            continue  # older converters wrote names as {"motors": [...]} and 2-D numeric features
        elif len(shape) != 1:
            _fail(path, f"features.{key}.shape", "(n,) for a numeric feature", shape)
        names = ft["names"]
        if ft["dtype"] != "video" and names is not None and (not isinstance(names, list) or len(names) != shape[0]):
            _fail(path, f"features.{key}.names", f"null or {shape[0]} names", names)
    return video_keys


def _check_info(root: Path, strict: bool) -> tuple[dict[str, Any], list[str]]:
    path = root / INFO_PATH
    info = _load_json(path)
    missing = [k for k in INFO_KEYS if k not in info]
    if missing:
        _fail(path, "keys", f"{list(INFO_KEYS)}", f"missing {missing}")
    if info["codebase_version"] != CODEBASE_VERSION:
        _fail(path, "codebase_version", repr(CODEBASE_VERSION), info["codebase_version"])
    if not isinstance(info["fps"], int) or info["fps"] <= 0:
        _fail(path, "fps", "a positive int [Hz]", info["fps"])
    if info["data_path"] != DATA_PATH:
        _fail(path, "data_path", repr(DATA_PATH), info["data_path"])
    video_keys = _check_features(path, info["features"], strict)
    if video_keys and info["video_path"] != VIDEO_PATH:
        _fail(path, "video_path", repr(VIDEO_PATH), info["video_path"])
    if info["splits"] != {"train": f"0:{info['total_episodes']}"}:
        _fail(path, "splits", f"{{'train': '0:{info['total_episodes']}'}}", info["splits"])
    return info, video_keys


def _check_stats(root: Path, info: dict[str, Any]) -> dict[str, Any]:
    path = root / STATS_PATH
    stats = _load_json(path)
    for key, ft in info["features"].items():
        st = stats.get(key)
        if st is None or set(st) != set(STAT_KEYS):
            _fail(path, key, f"stats {list(STAT_KEYS)}", sorted(st) if st else "missing")
        want = [[[0.0]]] * 3 if ft["dtype"] == "video" else [0.0] * ft["shape"][0]
        for s in STAT_KEYS:
            if s == "count":
                if not (isinstance(st[s], list) and len(st[s]) == 1 and isinstance(st[s][0], int)):
                    _fail(path, f"{key}.count", "[n]", st[s])
            elif _shape_of(st[s]) != _shape_of(want):
                _fail(path, f"{key}.{s}", f"shape {_shape_of(want)}", f"shape {_shape_of(st[s])}")
    return stats


def _shape_of(x: Any) -> tuple[int, ...]:
    return (len(x),) + _shape_of(x[0]) if isinstance(x, list) and x else ()


def _read_parquet(pq: Any, path: Path) -> Any:
    if not path.is_file():
        _fail(path, "file", "present", "missing")
    try:
        return pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a bad file
        _fail(path, "contents", "a parquet file", f"unreadable ({exc})")


def _check_tasks(pa: Any, root: Path) -> dict[int, str]:
    path = root / TASKS_PATH
    table = _read_parquet(pa.parquet, path)
    pandas_meta = json.loads((table.schema.metadata or {}).get(b"pandas", b"{}"))
    index_cols = pandas_meta.get("index_columns", [])
    if "task_index" not in table.column_names or len(index_cols) != 1 or index_cols[0] not in table.column_names:
        _fail(path, "columns", "task_index and a pandas index column of task strings", table.column_names)
    rows = table.to_pydict()
    return {int(i): str(t) for i, t in zip(rows["task_index"], rows[index_cols[0]])}


def _check_episodes(pa: Any, root: Path, info: dict[str, Any], video_keys: list[str],
                    strict: bool) -> list[dict[str, Any]]:
    files = sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        _fail(root / "meta/episodes", "files", "chunk-*/file-*.parquet", "none")
    columns = list(EPISODE_COLUMNS) + [f"videos/{k}/{c}" for k in video_keys
                                       for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
    if strict:
        columns += [f"stats/{k}/{s}" for k in info["features"] for s in STAT_KEYS]
    episodes: list[dict[str, Any]] = []
    for path in files:
        table = _read_parquet(pa.parquet, path)
        missing = [c for c in columns if c not in table.column_names]
        if missing:
            _fail(path, "columns", "LeRobot v3.0 episode metadata", f"missing {missing[:6]}")
        for c in columns:
            t = table.schema.field(c).type
            ok = (pa.types.is_list(t) if c == "tasks" or c.startswith("stats/")
                  else pa.types.is_floating(t) if c.endswith("_timestamp") else pa.types.is_integer(t))
            if not ok:
                _fail(path, f"column {c}", "list" if c == "tasks" or c.startswith("stats/") else "a number", str(t))
        keep = [c for c in table.column_names if not c.startswith("stats/")]
        episodes += table.select(keep).to_pylist()
    episodes.sort(key=lambda e: e["episode_index"])
    if [e["episode_index"] for e in episodes] != list(range(info["total_episodes"])):
        _fail(root / "meta/episodes", "episode_index", f"0..{info['total_episodes'] - 1}",
              [e["episode_index"] for e in episodes][:10])
    start = 0
    for e in episodes:
        if e["dataset_from_index"] != start or e["dataset_to_index"] - start != e["length"]:
            _fail(root / "meta/episodes", f"episode {e['episode_index']} dataset_from/to_index",
                  f"[{start}, {start + e['length']})", f"[{e['dataset_from_index']}, {e['dataset_to_index']})")
        start = e["dataset_to_index"]
    if start != info["total_frames"]:
        _fail(root / INFO_PATH, "total_frames", f"{start} (sum of episode lengths)", info["total_frames"])
    return episodes


def _check_data(pa: Any, root: Path, info: dict[str, Any], episodes: list[dict[str, Any]], strict: bool) -> None:
    expected = {k: arrow_type(ft) for k, ft in info["features"].items()
                if ft["dtype"] in _NUMERIC and len(ft["shape"]) == 1}
    order = [k for k, ft in info["features"].items() if ft["dtype"] != "video"]
    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in episodes})
    seen = 0
    for c, f in files:
        path = root / chunk_file(info["data_path"], c, f)
        table = _read_parquet(pa.parquet, path)
        if (table.column_names != order) if strict else not set(order) <= set(table.column_names):
            _fail(path, "columns", f"{order} (the non-video features, in order)", table.column_names)
        for k, t in expected.items():
            got = table.schema.field(k).type
            if not (got.equals(t) or (not strict and pa.types.is_list(t) and pa.types.is_list(got)
                                      and got.value_type.equals(t.value_type))):
                _fail(path, f"column {k}", str(t), str(got))
        seen += table.num_rows
    if seen != info["total_frames"]:
        _fail(root / "data", "rows", f"{info['total_frames']} (total_frames)", seen)


def _check_videos(root: Path, info: dict[str, Any], episodes: list[dict[str, Any]],
                  video_keys: list[str]) -> dict[str, dict[str, Any]]:
    from vitac.runtime.datasets.video import video_info

    out = {}
    fps = info["fps"]
    for key in video_keys:
        ft = info["features"][key]
        for c, f in sorted({(e[f"videos/{key}/chunk_index"], e[f"videos/{key}/file_index"]) for e in episodes}):
            rel = chunk_file(info["video_path"], c, f, video_key=key)
            got = video_info(root / rel)
            want = {"video.height": ft["shape"][0], "video.width": ft["shape"][1], "video.fps": fps}
            for k, v in want.items():
                if got[k] != v:
                    _fail(root / rel, k, repr(v), got[k])
            for k in ("video.codec", "video.pix_fmt"):
                if got[k] != ft["info"][k]:
                    _fail(root / rel, k, f"{ft['info'][k]!r} (info.json)", got[k])
            if got["video.codec"] not in VIDEO_CODECS:
                _fail(root / rel, "video.codec", f"one of {sorted(VIDEO_CODECS)}", got["video.codec"])
            out[rel] = got
    return out


def check_dataset(root: str | Path, *, videos: bool = True, strict: bool = True) -> DatasetCheck:
    """Check a LeRobotDataset v3.0 directory against the facts of this module.

    Checks ``info.json`` (keys, version, fps, templates, splits, every feature's dtype/shape/
    names, video info keys), ``stats.json`` (every feature, every statistic and its shape),
    ``tasks.parquet`` (pandas-indexed task strings), the episode metadata (columns and their
    arrow types, contiguous ``dataset_from/to_index``, lengths summing to ``total_frames``),
    every data parquet (column names in feature order, arrow types) and, with ``videos``,
    every video file's stream (codec, pixel format, integer fps, size) against ``info.json``.
    ``strict=False`` (what import needs of a dataset LeRobot or a converter wrote) skips
    ``stats.json`` and the ``stats/...`` columns, allows extra parquet columns in any order
    and variable-length lists where LeRobot writes fixed-size ones.

    Raises:
        LeRobotFormatError: the first fact that fails, naming the file and the field.
    """
    root = Path(root)
    pa = require_pyarrow()
    if not root.is_dir():
        _fail(root, "directory", "a LeRobot dataset directory", "missing")
    info, video_keys = _check_info(root, strict)
    stats = _check_stats(root, info) if strict else {}
    tasks = _check_tasks(pa, root)
    if len(tasks) != info["total_tasks"]:
        _fail(root / TASKS_PATH, "rows", f"{info['total_tasks']} (total_tasks)", len(tasks))
    episodes = _check_episodes(pa, root, info, video_keys, strict)
    _check_data(pa, root, info, episodes, strict)
    streams = _check_videos(root, info, episodes, video_keys) if videos else {}
    return DatasetCheck(root=root, info=info, stats=stats, tasks=tasks, episodes=episodes, video_keys=video_keys,
                        videos=streams)
