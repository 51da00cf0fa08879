"""``vitac dataset export|import|check``: episode files to and from LeRobotDataset v3.0 (docs/lerobot.md).

- ``vitac dataset export --format lerobot EPISODE_DIR OUT [--vcodec libsvtav1|h264]
  [--crf-top 30] [--crf-tactile 30] [--overwrite] [--json]``: write a LeRobot v3.0 dataset
  (:func:`vitac.runtime.datasets.lerobot_export.export_lerobot`), checked against the
  format's schema before it is renamed into place.
- ``vitac dataset import LEROBOT_DIR OUT_EPISODE_DIR [--mapping mapping.yaml] [--overwrite]
  [--json]``: one episode file per LeRobot episode
  (:func:`vitac.runtime.datasets.lerobot_import.import_lerobot`).
- ``vitac dataset check LEROBOT_DIR [--lenient]``: the schema check alone.

Needs the ``datasets`` extra (pyarrow, PyAV): ``pip install vitac-tracing[datasets]``.
Errors name the file and the field and exit 1 without a traceback.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-commands ``export``, ``import``, ``check``."""
    sub = parser.add_subparsers(dest="action", required=True)
    ex = sub.add_parser("export", help="episode files -> a LeRobotDataset v3.0 directory")
    ex.add_argument("--format", choices=["lerobot"], default="lerobot", help="dataset format (lerobot: v3.0)")
    ex.add_argument("episodes", type=Path, help="directory of episode files (.hdf5), or one file")
    ex.add_argument("out", type=Path, help="dataset directory to create")
    ex.add_argument("--vcodec", choices=["libsvtav1", "h264"], default="libsvtav1",
                    help="video codec (default libsvtav1: AV1, LeRobot's default)")
    ex.add_argument("--crf-top", type=int, default=30, help="top camera quality, lower = better (default 30)")
    ex.add_argument("--crf-tactile", type=int, default=30, help="tactile quality, lower = better (default 30)")
    ex.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    ex.add_argument("--json", action="store_true", help="one JSON document on stdout")
    im = sub.add_parser("import", help="a LeRobotDataset v3.0 -> episode files")
    im.add_argument("dataset", type=Path, help="LeRobot dataset directory (with meta/info.json)")
    im.add_argument("out", type=Path, help="directory for the episode files (created)")
    im.add_argument("--mapping", type=Path, default=None,
                    help="YAML: our field -> LeRobot feature (state, action, top, tactile, ...)")
    im.add_argument("--overwrite", action="store_true", help="replace existing episode files")
    im.add_argument("--json", action="store_true", help="one JSON document on stdout")
    ck = sub.add_parser("check", help="check a directory against the LeRobot v3.0 schema")
    ck.add_argument("dataset", type=Path, help="LeRobot dataset directory")
    ck.add_argument("--lenient", action="store_true", help="what import needs only (no stats, extra columns allowed)")


def run(args: argparse.Namespace) -> int:
    """Run ``vitac dataset ACTION``; returns the exit status."""
    if args.action == "export":
        from vitac.runtime.datasets.lerobot_export import ExportOptions, export_lerobot

        report = export_lerobot(args.episodes, args.out, ExportOptions(
            vcodec=args.vcodec, crf_top=args.crf_top, crf_tactile=args.crf_tactile, overwrite=args.overwrite))
        if args.json:
            print(json.dumps(report.to_dict()))
        else:
            print(f"wrote {report.out}: LeRobotDataset v3.0, {report.episodes} episodes, {report.frames} frames, "
                  f"{len(report.features)} features, {args.vcodec} video ({report.seconds:.1f} s)")
            for item in report.left_out:
                print(f"  not exported: {item}")
        return 0
    if args.action == "import":
        from vitac.runtime.datasets.lerobot_import import import_lerobot, load_mapping

        mapping = load_mapping(args.mapping) if args.mapping is not None else None
        report = import_lerobot(args.dataset, args.out, mapping, overwrite=args.overwrite)
        if args.json:
            print(json.dumps(report.to_dict()))
        else:
            print(f"wrote {len(report.files)} episode files ({report.frames} frames) to {args.out}")
            for fld, key in report.sources.items():
                print(f"  {fld:<16} <- {key}")
        return 0
    from vitac.runtime.datasets.lerobot_schema import check_dataset

    c = check_dataset(args.dataset, strict=not args.lenient)
    print(f"{args.dataset}: LeRobotDataset {c.info['codebase_version']}, {c.info['total_episodes']} episodes, "
          f"{c.info['total_frames']} frames, {c.info['fps']} fps, videos {c.video_keys}: ok")
    return 0
