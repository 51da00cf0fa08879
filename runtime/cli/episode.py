"""``vitac episode info|show|recover|list``: inspect, picture, finalise and list episode files.

- ``vitac episode info FILE [--json] [--verify]``: schema, meta, length, duration, per-camera image size,
  codec and stored bytes per frame, labels and completion range, outcome, events, sim and
  prediction keys; ``--verify`` decodes every image. ``--json`` prints one JSON document on
  stdout and nothing else.
- ``vitac episode show FILE --out sheet.png [--frames N]``: a contact sheet
  (:mod:`vitac.runtime.contact_sheet`), written atomically.
- ``vitac episode view FILE [--save out.rrd | --connect [URL]] [--no-contact-shape]``: the episode
  logged to Rerun (:mod:`vitac.runtime.viewer.episode_log`; the ``viewer`` extra): saved as an
  ``.rrd`` beside the file (or ``--save``), or streamed to a running viewer with ``--connect``.
- ``vitac episode recover FILE.partial [--out FILE]``: finalise a file a crash left behind
  (:func:`vitac.runtime.episode.recover`); one that cannot be made whole is moved to
  ``quarantine/`` (nothing deleted), said in one line, exit status 1.
- ``vitac episode list DIR [--json]``: one line per episode from the directory's index
  (:mod:`vitac.runtime.episode.index`); a file that fails its checksums is named with the
  reason in one line on stderr and skipped.

A file that cannot be read (truncated, a checksum fails) gives one line naming the file, the
dataset and what failed, and exit status 1; never a traceback.
"""
from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path
from typing import Any

import numpy as np

from vitac.runtime.episode import Episode, recover
from vitac.runtime.episode.index import list_index

__all__ = ["add_arguments", "run", "episode_summary", "verify_images", "json_safe"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-commands ``info``, ``show``, ``view``, ``recover``, ``list``."""
    sub = parser.add_subparsers(dest="action", required=True)
    info = sub.add_parser("info", help="print a summary of an episode file")
    info.add_argument("file", type=Path, help="episode file (.hdf5)")
    info.add_argument("--json", action="store_true", help="one JSON document on stdout")
    info.add_argument("--partial", action="store_true", help="accept a file without the closing mark")
    info.add_argument("--verify", action="store_true", help="decode every image (exit 1 on a corrupt frame)")
    show = sub.add_parser("show", help="write a contact sheet of frames with the contact drawn")
    show.add_argument("file", type=Path, help="episode file (.hdf5)")
    show.add_argument("--out", type=Path, required=True, help="image file to write (.png)")
    show.add_argument("--frames", type=int, default=8, help="number of evenly spaced frames (default 8)")
    show.add_argument("--tile-height", type=int, default=240, help="image height in each tile [px]")
    show.add_argument("--partial", action="store_true", help="accept a file without the closing mark")
    view = sub.add_parser("view", help="log an episode to the Rerun viewer (saved as .rrd, or streamed)")
    view.add_argument("file", type=Path, help="episode file (.hdf5)")
    where = view.add_mutually_exclusive_group()
    where.add_argument("--save", type=Path, default=None, help="the .rrd file to write (default: FILE with .rrd)")
    where.add_argument("--connect", nargs="?", const="rerun+http://127.0.0.1:9876/proxy", default=None,
                       metavar="URL", help="stream to a running viewer (default URL rerun+http://127.0.0.1:9876/proxy)")
    view.add_argument("--no-contact-shape", action="store_true",
                      help="skip re-extracting the contact ellipse (no tactile decode)")
    view.add_argument("--partial", action="store_true", help="accept a file without the closing mark")
    rec = sub.add_parser("recover", help="finalise a .partial file left by a crash")
    rec.add_argument("file", type=Path, help="the .partial file")
    rec.add_argument("--out", type=Path, default=None, help="final name (default: FILE without .partial)")
    lst = sub.add_parser("list", help="list the episodes of a directory (unreadable files named and skipped)")
    lst.add_argument("directory", type=Path, help="episodes directory")
    lst.add_argument("--json", action="store_true", help="one JSON document on stdout")


def _stats(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"median": 0.0, "mean": 0.0, "max": 0.0}
    return {"median": float(np.median(values)), "mean": float(values.mean()), "max": float(values.max())}


def episode_summary(ep: Episode) -> dict[str, Any]:
    """Everything ``vitac episode info`` reports, as a JSON-able dict (sizes in [bytes])."""
    m = ep.meta
    cameras = {}
    for cam in ep.cameras:
        h, w = ep.image_size(cam)
        sizes = ep.image_bytes(cam)
        cameras[cam] = {"height": h, "width": w, "codec": ep.image_codec(cam),
                        "bytes_per_frame": _stats(sizes), "raw_bytes_per_frame": h * w * 3,
                        "compression_ratio": float(h * w * 3 / sizes.mean()) if sizes.size else None}
    labels = None
    if ep.labels is not None:
        lab = ep.labels
        labels = {"completion_min": float(lab.completion.min()) if len(lab) else None,
                  "completion_max": float(lab.completion.max()) if len(lab) else None,
                  "contact_fraction": float(lab.has_contact.mean()) if len(lab) else 0.0,
                  "centre_weight_mean": float(lab.centre_weight.mean()) if len(lab) else None,
                  "traced_length_m": lab.info.get("traced_length_m")}
    kinds = collections.Counter(e.get("kind", "?") for e in ep.events)
    attrs = ep.root_attrs
    return {
        "path": str(ep.path), "schema": ep.schema, "complete": ep.complete,
        "recovered": bool(attrs.get("recovered", False)), "created_utc": attrs.get("created_utc"),
        "meta": m.model_dump(mode="json"), "frames": len(ep), "duration_s": ep.duration_s,
        "cameras": cameras, "labels": labels, "outcome": ep.outcome,
        "events": {"count": len(ep.events), "kinds": dict(kinds)},
        "sim_keys": sorted(ep.sim), "prediction_keys": sorted(ep.predictions),
        "raw_actions": [k for k, v in (("cartesian", ep.action_cartesian), ("joint", ep.action_joint))
                        if v is not None],
        "file_bytes": ep.path.stat().st_size,
    }


def json_safe(value: Any) -> Any:
    """``value`` with non-finite floats replaced by None, so ``json.dumps`` writes strict JSON."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def verify_images(ep: Episode, camera: str) -> int:
    """Decode every frame of ``camera``; returns the count. EpisodeError names the first bad frame."""
    for i in range(len(ep)):
        ep.image(camera, i)
    return len(ep)


def _kb(x: float) -> str:
    return f"{x / 1e3:.1f} kB"


def _print_summary(s: dict[str, Any]) -> None:
    m = s["meta"]
    state = "complete" if s["complete"] else "PARTIAL (no closing mark)"
    print(f"{s['path']}  ({s['schema']}, {state}{', recovered' if s['recovered'] else ''})")
    print(f"  object       {m['object']} ({m['object_kind']}, {'sim' if m['sim'] else 'real'}), robot {m['robot']}, "
          f"state space {m['state_space']}")
    print(f"  frames       {s['frames']} at {m['fps']:g} Hz, {s['duration_s']:.2f} s")
    for cam, c in s["cameras"].items():
        ratio = f", {c['compression_ratio']:.1f}x" if c["compression_ratio"] else ""
        print(f"  {cam:<12} {c['width']}x{c['height']} {c['codec']:<5} {_kb(c['bytes_per_frame']['median'])}/frame "
              f"median (max {_kb(c['bytes_per_frame']['max'])}{ratio})")
    lab = s["labels"]
    if lab is None:
        print("  labels       none (run `vitac label`)")
    else:
        length = f", traced {lab['traced_length_m']:.3f} m" if lab.get("traced_length_m") is not None else ""
        print(f"  labels       completion {lab['completion_min']:.2f}..{lab['completion_max']:.2f}, contact on "
              f"{100 * lab['contact_fraction']:.0f} % of frames, mean centre weight {lab['centre_weight_mean']:.2f}"
              f"{length}")
    print(f"  outcome      {json.dumps(s['outcome']) if s['outcome'] is not None else 'not recorded'}")
    kinds = ", ".join(f"{k}: {n}" for k, n in s["events"]["kinds"].items())
    print(f"  events       {s['events']['count']}" + (f" ({kinds})" if kinds else ""))
    print(f"  sim          {', '.join(s['sim_keys']) or '-'}")
    print(f"  predictions  {', '.join(s['prediction_keys']) or '-'}")
    print(f"  raw actions  {', '.join(s['raw_actions']) or '-'}")
    if "verified_frames" in s:
        print(f"  verified     every image decodes ({', '.join(f'{c}: {n}' for c, n in s['verified_frames'].items())})")
    if m["notes"]:
        print(f"  notes        {m['notes']}")
    print(f"  file         {s['file_bytes'] / 1e6:.2f} MB")


def _list(directory: Path, as_json: bool) -> int:
    """``vitac episode list``: readable episodes on stdout, each unreadable one in one line on stderr."""
    import sys

    entries = list_index(directory)
    good = [e for e in entries if e.error is None]
    bad = [e for e in entries if e.error is not None]
    if as_json:
        doc = {"directory": str(directory),
               "episodes": [{"id": e.id, "file": str(e.path), "object": e.object, "frames": e.frames,
                             "duration_s": e.duration_s, "outcome": e.outcome, "label": e.label} for e in good],
               "unreadable": [{"file": str(e.path), "error": e.error} for e in bad]}
        print(json.dumps(json_safe(doc), indent=2, allow_nan=False))
    else:
        for e in good:
            outcome = (e.label or {}).get("outcome") or (e.outcome or {}).get("outcome") or "-"
            print(f"{e.id:<40} {e.object or '-':<12} {e.frames:>6} frames {e.duration_s or 0.0:8.2f} s  {outcome}")
        print(f"{len(good)} episode(s) in {directory}" + (f"; {len(bad)} unreadable, skipped" if bad else ""))
    for e in bad:
        print(f"skipped {e.path}: {e.error}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``vitac episode ACTION``; returns the exit status."""
    if args.action == "recover":
        out = recover(args.file, args.out)
        with Episode.open(out) as ep:
            note = next((e.get("message", "") for e in reversed(ep.events) if e.get("kind") == "recovered"), "")
            dropped = f"; {note.split(', ', 1)[1]}" if ", " in note else ""
            print(f"recovered {args.file} -> {out} ({len(ep)} frames, every checksum verified{dropped})")
        return 0
    if args.action == "list":
        return _list(args.directory, args.json)
    if args.action == "view":
        from vitac.runtime.viewer.episode_log import view_episode

        s = view_episode(args.file, save=args.save, connect=args.connect, contact_shape=not args.no_contact_shape,
                         allow_partial=args.partial)
        verb = "sent to" if args.connect else "wrote"
        print(f"{verb} {s.target} ({s.frames} frames, contact on {s.contact_frames}, {s.events} events, "
              f"{len(s.entities)} entities, {s.elapsed_s:.2f} s)")
        return 0
    with Episode.open(args.file, allow_partial=args.partial) as ep:
        if args.action == "info":
            summary = episode_summary(ep)
            if args.verify:
                summary["verified_frames"] = {cam: verify_images(ep, cam) for cam in ep.cameras}
            if args.json:
                print(json.dumps(json_safe(summary), indent=2, allow_nan=False))
            else:
                _print_summary(summary)
            return 0
        from vitac.runtime.contact_sheet import write_contact_sheet

        out = write_contact_sheet(ep, args.out, frames=args.frames, tile_height=args.tile_height)
        print(f"wrote {out} ({min(args.frames, len(ep))} frames of {len(ep)})")
        return 0
