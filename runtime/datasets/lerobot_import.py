"""A LeRobotDataset v3.0 -> episode files (``vitac dataset import``), through the project's EpisodeWriter.

Reads what :mod:`~vitac.runtime.datasets.lerobot_export` writes exactly (the float64
``vitac.*`` copies of state and action, the labels, the tactile reference frames and episode
metadata under ``meta/vitac/``), and any v3.0 dataset with a top camera, a tactile camera and
a 16-vector state, with a mapping file (:class:`LeRobotMapping`) naming its keys when they
differ from ours, e.g.::

    state: observation.state
    action: action
    top: observation.images.cam_high
    tactile: observation.images.gelsight
    state_space: joint        # what the 16 numbers are (default: joint, or the export's)
    object: cable             # default: the task string without "trace the "
    object_kind: 1d

What a foreign dataset does not give is derived, never guessed: with a ``joint`` state the
joint positions and grippers are its elements and the TCP poses come from YuMi forward
kinematics (name an ``ee_pose`` key for another robot); a ``cartesian`` state gives the poses
and grippers, and the joint positions must be named (``joint_positions``), since they are
not recoverable. Video frames are matched to rows by ``from_timestamp + timestamp`` (within
a quarter frame period) as LeRobot does; both cameras are stored as lossless PNG by default,
so the only image loss is the video codec's.
"""
from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vitac.runtime.config import ConfigModel, build_config, read_yaml
from vitac.runtime.datasets.lerobot_features import CAMERA_FEATURES, VITAC_EPISODES_JSON
from vitac.runtime.datasets.lerobot_schema import (LeRobotFormatError, DatasetCheck, check_dataset, chunk_file,
                                                   require_pyarrow)
from vitac.runtime.datasets.video import decode_frames
from vitac.runtime.episode.codec import decode_image
from vitac.runtime.episode.maintenance import write_labels
from vitac.runtime.episode.schema import EpisodeMeta, Labels
from vitac.runtime.episode.writer import EpisodeWriter
from vitac.runtime.errors import ConfigError

__all__ = ["LeRobotMapping", "ImportReport", "load_mapping", "import_lerobot"]


class LeRobotMapping(ConfigModel):
    """Which LeRobot features hold our fields (a YAML file; module docstring).

    Attributes:
        state, action: 16-vector features. top, tactile: camera features (video or image).
        ee_pose, joint_positions, gripper: optional features of 14/14/2 elements.
        state_space: what ``state``/``action`` are (default: the export's, else ``joint``).
        object, object_kind, sim, robot: episode metadata when the dataset has no vitac metadata.
    """

    state: str = "observation.state"
    action: str = "action"
    top: str = CAMERA_FEATURES["top"]
    tactile: str = CAMERA_FEATURES["tactile"]
    ee_pose: str | None = None
    joint_positions: str | None = None
    gripper: str | None = None
    state_space: Literal["cartesian", "joint"] | None = None
    object: str | None = None
    object_kind: Literal["1d", "2d"] = "1d"
    sim: bool = False
    robot: str | None = None


def load_mapping(path: str | Path) -> LeRobotMapping:
    """A :class:`LeRobotMapping` from a YAML file. Raises ConfigError naming the field and file."""
    data = read_yaml(Path(path))
    if data is not None and not isinstance(data, dict):
        raise ConfigError("mapping", type(data).__name__, "a YAML mapping of our field -> LeRobot feature", path)
    return build_config(LeRobotMapping, data, path)


@dataclass
class ImportReport:
    """What an import wrote: the episode files, frames, where each field came from."""

    files: list[Path]
    frames: int
    sources: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"files": [str(p) for p in self.files], "frames": self.frames, "sources": self.sources}


def _column(pa: Any, table: Any, key: str, size: int, path: Path) -> np.ndarray:
    """``(T, size)`` float64 of a numeric feature column (scalar, fixed-size or variable list)."""
    if key not in table.column_names:
        raise LeRobotFormatError(path, f"column {key!r}", "present (see the mapping file)", "missing")
    col = table.column(key).combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type):
        values = col.flatten().to_numpy(zero_copy_only=False)
    else:
        values = col.to_numpy(zero_copy_only=False)
    if values.size != len(table) * size:
        raise LeRobotFormatError(path, f"column {key!r}", f"{size} numbers per row",
                                 f"{values.size / max(len(table), 1):g} per row")
    return np.asarray(values, dtype=np.float64).reshape(len(table), size)


class _Source:
    """Reads one dataset: its check, its vitac metadata, data tables by file, camera frames by episode."""

    def __init__(self, root: Path, mapping: LeRobotMapping):
        self.pa = require_pyarrow()
        self.root, self.m = root, mapping
        self.check: DatasetCheck = check_dataset(root, videos=False, strict=False)
        self.info = self.check.info
        self.fps = int(self.info["fps"])
        features = self.info["features"]
        for fld, size in (("state", 16), ("action", 16)):
            key = getattr(mapping, fld)
            ft = features.get(key)
            if ft is None or ft["dtype"] in ("video", "image", "string") or list(ft["shape"]) != [size]:
                raise LeRobotFormatError(root / "meta/info.json", f"features.{key} (mapping.{fld})",
                                         f"a numeric feature of shape [{size}]", repr(ft) if ft else "missing")
        for cam in CAMERA_FEATURES:
            key = getattr(mapping, cam)
            ft = features.get(key)
            if ft is None or ft["dtype"] not in ("video", "image"):
                raise LeRobotFormatError(root / "meta/info.json", f"features.{key} (mapping.{cam})",
                                         f"a video or image feature (cameras: "
                                         f"{[k for k, f in features.items() if f['dtype'] in ('video', 'image')]})",
                                         repr(ft) if ft else "missing")
        vpath = root / VITAC_EPISODES_JSON
        self.vitac: dict[int, dict[str, Any]] = {}
        if vpath.is_file():
            try:
                self.vitac = {int(e["episode_index"]): e for e in json.loads(vpath.read_text())["episodes"]}
            except (ValueError, KeyError, TypeError) as exc:
                raise LeRobotFormatError(vpath, "contents", "vitac episode metadata JSON", f"malformed ({exc})") from None
        self._tables: dict[tuple[int, int], Any] = {}

    def rows(self, ep: dict[str, Any]) -> tuple[Any, Path]:
        """The episode's data rows in frame order, and their file."""
        pa = self.pa
        key = (int(ep["data/chunk_index"]), int(ep["data/file_index"]))
        path = self.root / chunk_file(self.info["data_path"], *key)
        if key not in self._tables:
            self._tables = {key: pa.parquet.read_table(path)}  # one file held at a time
        table = self._tables[key]
        import pyarrow.compute as pc

        rows = table.filter(pc.equal(table.column("episode_index"), ep["episode_index"]))
        rows = rows.sort_by("frame_index")
        if len(rows) != ep["length"]:
            raise LeRobotFormatError(path, f"rows of episode {ep['episode_index']}", f"{ep['length']} (its length)",
                                     str(len(rows)))
        return rows, path

    def frames(self, cam: str, ep: dict[str, Any], rows: Any, data_path: Path) -> Iterator[np.ndarray]:
        """The camera's RGB frames of the episode's rows, in row order."""
        key = getattr(self.m, cam)
        if self.info["features"][key]["dtype"] == "image":
            for i, cell in enumerate(rows.column(key).to_pylist()):
                h, w = self.info["features"][key]["shape"][:2]
                yield decode_image(np.frombuffer(cell["bytes"], np.uint8), "png", h, w, f"{key}[{i}]", data_path)
            return
        path = self.root / chunk_file(self.info["video_path"], int(ep[f"videos/{key}/chunk_index"]),
                                      int(ep[f"videos/{key}/file_index"]), video_key=key)
        start = float(ep[f"videos/{key}/from_timestamp"])
        end = float(ep[f"videos/{key}/to_timestamp"])
        tol = 0.25 / self.fps
        stream = decode_frames(path, start, end + tol)
        for j, ts in enumerate(rows.column("timestamp").to_numpy()):
            want = start + float(ts)
            for t, img in stream:
                if abs(t - want) <= tol:
                    yield img
                    break
                if t > want + tol:
                    raise LeRobotFormatError(path, f"frame of episode {ep['episode_index']} row {j}",
                                             f"a frame at {want:.4f} s", f"the next one at {t:.4f} s")
            else:
                raise LeRobotFormatError(path, f"frame of episode {ep['episode_index']} row {j}",
                                         f"a frame at {want:.4f} s", "the video ends before it")


def _meta(src: _Source, ep: dict[str, Any], state_space: str) -> EpisodeMeta:
    v = src.vitac.get(int(ep["episode_index"]))
    if v is not None:
        return EpisodeMeta.model_validate(v["meta"])
    task = src.check.tasks.get(0, "") if not ep.get("tasks") else ep["tasks"][0]
    obj = src.m.object or (task[len("trace the "):] if task.startswith("trace the ") else task) or "unknown"
    return EpisodeMeta(fps=float(src.fps), sim=src.m.sim, object=obj, object_kind=src.m.object_kind,
                       robot=src.m.robot or src.info.get("robot_type") or "yumi", state_space=state_space,
                       notes=f"imported from LeRobot dataset {src.root.name} episode {ep['episode_index']}"
                             + (f" (task: {task})" if task else ""))


def _fields(src: _Source, rows: Any, path: Path, state_space: str, sources: dict[str, str]) -> dict[str, np.ndarray]:
    """The per-frame vectors of one episode (module docstring: what is derived and how)."""
    pa, m, feats = src.pa, src.m, src.info["features"]

    def named(fld: str, default: str) -> str | None:
        key = getattr(m, fld, None) or (default if default in feats else None)
        return key

    exact = {"state": "vitac.state_float64", "action": "vitac.action_float64"}
    out: dict[str, np.ndarray] = {}
    for fld in ("state", "action"):
        key = getattr(m, fld)
        if key == {"state": "observation.state", "action": "action"}[fld] and exact[fld] in feats:
            key = exact[fld]
        out[fld] = _column(pa, rows, key, 16, path)
        sources[fld] = key
    for fld, size in (("ee_pose", 14), ("joint_positions", 14), ("gripper", 2)):
        key = named(fld, f"observation.{fld}")
        if key is not None:
            out[fld] = _column(pa, rows, key, size, path)
            sources[fld] = key
    s = out["state"]
    if "gripper" not in out:
        out["gripper"], sources["gripper"] = s[:, 14:16], f"{sources['state']}[14:16]"
    if state_space == "joint":
        if "joint_positions" not in out:
            out["joint_positions"], sources["joint_positions"] = s[:, :14], f"{sources['state']}[0:14]"
        if "ee_pose" not in out:
            from vitac.runtime.kinematics import YumiKinematics

            kin = YumiKinematics()
            out["ee_pose"] = np.stack([kin.ee_pose(q) for q in out["joint_positions"]])
            sources["ee_pose"] = "YuMi forward kinematics of joint_positions"
    else:
        if "ee_pose" not in out:
            out["ee_pose"], sources["ee_pose"] = s[:, :14], f"{sources['state']}[0:14]"
        if "joint_positions" not in out:
            raise ConfigError("mapping.joint_positions", None, "a 14-vector feature: a cartesian state gives no "
                              f"joint angles (features: {sorted(feats)})")
    time_key = "vitac.timestamp_s" if "vitac.timestamp_s" in feats else "timestamp"
    out["timestamp"], sources["timestamp"] = _column(pa, rows, time_key, 1, path)[:, 0], time_key
    for fld, key in (("action_cartesian", "vitac.action_raw_cartesian"), ("action_joint", "vitac.action_raw_joint")):
        if key in feats:
            out[fld] = _column(pa, rows, key, 16, path)
    for fld, size in (("completion", 1), ("centre_weight", 1), ("contact_uv", 2), ("contact_world", 3)):
        if f"labels.{fld}" in feats:
            out[f"labels.{fld}"] = _column(pa, rows, f"labels.{fld}", size, path)
    return out


def import_lerobot(root: str | Path, out_dir: str | Path, mapping: LeRobotMapping | None = None, *,
                   overwrite: bool = False, top_codec: str = "png", tactile_codec: str = "png") -> ImportReport:
    """Import every episode of a LeRobot v3.0 dataset into episode files in ``out_dir`` (created).

    Args:
        root: the dataset directory. out_dir: where the ``.hdf5`` files go.
        mapping: the keys (default: ours). overwrite: replace existing episode files.
        top_codec, tactile_codec: how the frames are stored (default lossless PNG).

    Raises:
        LeRobotFormatError: the dataset is not v3.0, or a feature, column, file or frame the
            mapping names is missing or malformed (naming the file and the field).
        ConfigError: the mapping cannot give a field the episode file needs.
        EpisodeError: an output file exists (without ``overwrite``).
    """
    root, out_dir = Path(root), Path(out_dir)
    src = _Source(root, mapping if mapping is not None else LeRobotMapping())
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    frames = 0
    sources: dict[str, str] = {}
    for ep in src.check.episodes:
        i = int(ep["episode_index"])
        v = src.vitac.get(i, {})
        state_space = src.m.state_space or v.get("meta", {}).get("state_space") or "joint"
        meta = _meta(src, ep, state_space)
        rows, path = src.rows(ep)
        f = _fields(src, rows, path, meta.state_space, sources)
        name = Path(v.get("source") or f"episode_{i:06d}.hdf5").name
        target = out_dir / name
        w = EpisodeWriter(target, meta, top=top_codec, tactile=tactile_codec, overwrite=overwrite)
        try:
            if v.get("tactile_reference"):
                ref_path = root / v["tactile_reference"]
                data = np.fromfile(ref_path, np.uint8) if ref_path.is_file() else np.zeros(0, np.uint8)
                h, wd = src.info["features"][src.m.tactile]["shape"][:2]
                w.set_tactile_reference(decode_image(data, "png", h, wd, "tactile reference", ref_path))
            tops, tacts = src.frames("top", ep, rows, path), src.frames("tactile", ep, rows, path)
            for j in range(len(rows)):
                w.append(top=next(tops), tactile=next(tacts), ee_pose=f["ee_pose"][j],
                         joint_positions=f["joint_positions"][j], gripper=f["gripper"][j], qpos=f["state"][j],
                         action=f["action"][j], timestamp=float(f["timestamp"][j]),
                         action_cartesian=f["action_cartesian"][j] if "action_cartesian" in f else None,
                         action_joint=f["action_joint"][j] if "action_joint" in f else None)
            for e in v.get("events") or []:
                e = dict(e)
                w.add_event(e.pop("time_s", 0.0), e.pop("kind", "event"), e.pop("message", ""), **e)
            if v.get("outcome"):
                w.set_outcome(v["outcome"])
            target = w.close()
        except BaseException:
            w.discard()  # a dataset that fails half-way leaves no episode file behind
            raise
        if {"labels.completion", "labels.centre_weight", "labels.contact_uv"} <= set(f):
            write_labels(target, Labels(contact_uv=f["labels.contact_uv"], completion=f["labels.completion"][:, 0],
                                        centre_weight=f["labels.centre_weight"][:, 0],
                                        contact_world=f.get("labels.contact_world"),
                                        info=v.get("labels_info") or {"source": f"LeRobot dataset {root}"}))
        files.append(target)
        frames += len(rows)
    return ImportReport(files=files, frames=frames, sources=sources)
