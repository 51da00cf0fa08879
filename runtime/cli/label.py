"""``vitac label DIR [--force] [--json]``: write contact and completion labels into episode files.

Labels every complete episode file in ``DIR`` (or the single FILE given) with
:func:`vitac.runtime.labeller.label_episode` and stores them with
:func:`vitac.runtime.episode.write_labels` (atomic). Files already labelled are skipped
unless ``--force``. A file that cannot be labelled (no contact on any frame, unreadable) is
reported and the others go on; the exit status is 1 if any failed. ``--workers N`` labels
N files at once in separate processes (decoding PNG tactile frames dominates the time). A progress bar goes to
stderr; with ``--json`` stdout carries one JSON document and nothing else.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from vitac.runtime.cli.episode import json_safe
from vitac.runtime.episode import Episode, list_episodes, write_labels
from vitac.runtime.errors import EpisodeError, InputError, VitacError

__all__ = ["add_arguments", "run", "label_files", "label_file"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``DIR``, ``--force``, ``--json``, ``--workers``, ``--contact-config``."""
    parser.add_argument("path", type=Path, help="directory of episode files (or one file)")
    parser.add_argument("--force", action="store_true", help="relabel files that already have labels")
    parser.add_argument("--json", action="store_true", help="one JSON summary document on stdout")
    parser.add_argument("--workers", type=int, default=1, help="files labelled in parallel processes (default 1)")
    parser.add_argument("--contact-config", type=Path, default=None,
                        help="YAML ContactConfig for the contact extractor (default: the episode's "
                             "meta extra['contact'] if any, else ContactConfig defaults)")


def _files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.exists():
        raise EpisodeError(path, "does not exist")
    return list_episodes(path)


def label_file(path: Path, force: bool = False, contact_config: dict | None = None) -> tuple[str, dict[str, Any]]:
    """Label one file; returns ``(status, entry)`` with status ``labelled``, ``skipped`` or ``failed``."""
    from vitac.runtime.contact import ContactConfig, ContactExtractor
    from vitac.runtime.labeller import label_episode

    t0 = time.perf_counter()
    try:
        with Episode.open(path) as ep:
            if ep.labels is not None and not force:
                return "skipped", {"path": str(path), "reason": "already labelled (use --force)"}
            extractor = None
            if contact_config is not None:
                extractor = ContactExtractor(ContactConfig.model_validate(contact_config),
                                             reference=ep.tactile_reference)
            labels = label_episode(ep, extractor=extractor)
        write_labels(path, labels)
    except VitacError as exc:
        return "failed", {"path": str(path), "error": str(exc)}
    info = labels.info
    return "labelled", {
        "path": str(path), "frames": len(labels), "contact_fraction": info["contact_fraction"],
        "traced_length_m": info["traced_length_m"], "first_contact_frame": info["first_contact_frame"],
        "final_frame": info["final_frame"], "seconds": time.perf_counter() - t0}


def label_files(files: list[Path], *, force: bool = False, contact_config: Path | None = None,
                progress: bool = True, workers: int = 1) -> dict[str, Any]:
    """Label ``files`` (in ``workers`` processes); returns ``{"labelled", "skipped", "failed"}`` entry lists.

    Raises:
        ConfigError: the contact config file is missing or invalid.
    """
    from vitac.runtime.config import load_config
    from vitac.runtime.contact import ContactConfig

    config = load_config(ContactConfig, contact_config).model_dump() if contact_config is not None else None
    out: dict[str, list] = {"labelled": [], "skipped": [], "failed": []}
    bar = tqdm(total=len(files), desc="labelling", unit="episode", disable=None if progress else True)
    if workers <= 1 or len(files) <= 1:
        results = []
        for path in files:
            results.append(label_file(path, force, config))
            bar.update()
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(files))) as pool:
            futures = [pool.submit(label_file, path, force, config) for path in files]
            for fut in futures:
                fut.add_done_callback(lambda _: bar.update())
            results = [fut.result() for fut in futures]
    bar.close()
    for status, entry in results:
        out[status].append(entry)
    return out


def run(args: argparse.Namespace) -> int:
    """Run ``vitac label``; returns 0 when every file was labelled or skipped, 1 otherwise."""
    files = _files(args.path)
    if args.workers < 1:
        raise InputError("--workers", ">= 1", str(args.workers))
    summary = label_files(files, force=args.force, contact_config=args.contact_config, workers=args.workers)
    summary["files"] = len(files)
    if args.json:
        print(json.dumps(json_safe(summary), indent=2, allow_nan=False))
    else:
        for e in summary["labelled"]:
            print(f"labelled {e['path']}: {e['frames']} frames, contact on {100 * e['contact_fraction']:.0f} %, "
                  f"traced {e['traced_length_m']:.3f} m")
        for e in summary["failed"]:
            print(f"FAILED   {e['path']}: {e['error']}")
        print(f"{len(files)} file(s): {len(summary['labelled'])} labelled, {len(summary['skipped'])} skipped "
              f"(already labelled), {len(summary['failed'])} failed")
    return 1 if summary["failed"] else 0
