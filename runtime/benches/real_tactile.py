"""Contact extraction measured on the real-image test set (``tests/data/real_tactile/``).

The set holds real GelSight Mini and DIGIT frames from public repositories with hand labels
(``manifest.json``, described in the set's ``README.md``): for a contact frame the contact
centre ``(u, v)`` [px], the long-axis angle [deg] (None for round imprints), the number of
contacts and a tolerance [px]; no-contact frames carry ``contact: false``. Each frame lists
its reference frames by kind:

- ``same_session``: a no-contact frame of the same capture session;
- ``other_session``: the same sensor model at another session / moment (brightness drift);
- ``other_unit``: another unit of the same model (harsher than real use);
- ``session_median``: derived from the session's contact frames (a per-pixel median), the
  nearest thing to a calibration where no no-contact frame was published.

:func:`measure_real_set` runs an extractor on every frame with each kind of reference it
has, and without any reference, and returns per-sensor figures: contacts found within the
tolerance (k of n), centre error median / max, angle error, and false contacts on
no-contact frames. It reads only the shipped files (no network) and needs no torch.

``extractor_factory(reference)`` gets an RGB uint8 reference frame, or None, and returns
an object whose ``extract(rgb)`` gives a contact (``u``, ``v``, ``angle_rad``; optionally
``n_contacts`` and ``degraded``) or None. An exception from ``extract`` (or from the
factory) counts as a refusal: no contact reported.
"""
from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

__all__ = [
    "DEFAULT_MANIFEST", "REFERENCE_KINDS", "load_manifest", "load_image", "validate_manifest",
    "measure_real_set", "format_figures",
]

DEFAULT_MANIFEST = Path(__file__).resolve().parents[2] / "tests" / "data" / "real_tactile" / "manifest.json"
REFERENCE_KINDS = ("same_session", "other_session", "other_unit", "session_median")
MODES = REFERENCE_KINDS + ("none",)
PERMISSIVE_OR_COPYLEFT = {"MIT", "BSD-2-Clause", "BSD-3-Clause", "Apache-2.0", "CC0-1.0", "CC-BY-4.0",
                          "CC-BY-SA-4.0", "GPL-3.0-only", "GPL-3.0-or-later"}


def load_manifest(path: str | Path | None = None) -> tuple[dict, Path]:
    """The manifest and the folder its image paths are relative to."""
    p = Path(path) if path is not None else DEFAULT_MANIFEST
    if not p.is_file():
        raise FileNotFoundError(f"real tactile manifest not found: {p} (pass its path; the set lives in tests/data/real_tactile/)")
    return json.loads(p.read_text()), p.parent


def load_image(root: Path, file: str) -> np.ndarray:
    """A shipped image as RGB uint8 (H, W, 3)."""
    bgr = cv2.imread(str(root / file), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"cannot read tactile image {root / file}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def validate_manifest(manifest: dict, root: Path) -> list[str]:
    """Problems with the manifest (empty when valid): files, licences, labels, references."""
    problems: list[str] = []
    sources = manifest.get("sources", {})
    images = manifest.get("images", [])
    by_file = {im.get("file"): im for im in images}
    if len(by_file) != len(images):
        problems.append("duplicate file names")
    for name, src in sources.items():
        for key in ("repository", "commit", "licence", "licence_file", "licence_copy"):
            if not src.get(key):
                problems.append(f"source {name}: no {key}")
        if src.get("licence") not in PERMISSIVE_OR_COPYLEFT:
            problems.append(f"source {name}: licence {src.get('licence')!r} not one that allows redistribution")
        if src.get("licence_copy") and not (root / src["licence_copy"]).is_file():
            problems.append(f"source {name}: licence copy {src['licence_copy']} missing")
        if len(str(src.get("commit", ""))) != 40:
            problems.append(f"source {name}: commit is not a full hash")
    for im in images:
        f = im.get("file", "?")
        for key in ("sensor_kind", "session", "source", "source_path", "repository", "commit", "licence",
                    "licence_file", "licence_copy", "scale", "contact", "references", "markers", "size_wh"):
            if key not in im:
                problems.append(f"{f}: no {key}")
        if im.get("source") not in sources:
            problems.append(f"{f}: unknown source {im.get('source')!r}")
        elif sources[im["source"]]["licence"] != im.get("licence"):
            problems.append(f"{f}: licence differs from its source's")
        if im.get("simulated"):
            problems.append(f"{f}: simulated frames do not belong in the real set")
        if not (root / f).is_file():
            problems.append(f"{f}: file missing")
            continue
        a = cv2.imread(str(root / f), cv2.IMREAD_COLOR)
        if a is None or a.ndim != 3:
            problems.append(f"{f}: not a readable colour image")
            continue
        h, w = a.shape[:2]
        if list(im.get("size_wh", [])) != [w, h]:
            problems.append(f"{f}: size {w}x{h} differs from size_wh {im.get('size_wh')}")
        labels = im.get("labels")
        if im.get("contact"):
            if im.get("derived"):
                problems.append(f"{f}: a derived frame must not be a labelled contact")
            if not labels:
                problems.append(f"{f}: contact frame without labels")
            else:
                u, v = labels.get("centre_uv", [None, None])
                if u is None or not (0 <= u <= w - 1 and 0 <= v <= h - 1):
                    problems.append(f"{f}: centre {labels.get('centre_uv')} outside the {w}x{h} image")
                ang = labels.get("angle_deg")
                if ang is not None and not 0 <= ang < 180:
                    problems.append(f"{f}: angle {ang} not in [0, 180)")
                if not labels.get("tolerance_px", 0) > 0:
                    problems.append(f"{f}: tolerance must be > 0")
                if not int(labels.get("n_contacts", 0)) >= 1:
                    problems.append(f"{f}: n_contacts must be >= 1")
        elif labels:
            problems.append(f"{f}: no-contact frame with contact labels")
        for kind, refs in im.get("references", {}).items():
            if kind not in REFERENCE_KINDS:
                problems.append(f"{f}: unknown reference kind {kind!r}")
            for r in refs:
                ref = by_file.get(r)
                if ref is None:
                    problems.append(f"{f}: reference {r} not in the manifest")
                elif ref.get("contact"):
                    problems.append(f"{f}: reference {r} is a contact frame")
                elif ref.get("size_wh") != im.get("size_wh"):
                    problems.append(f"{f}: reference {r} has another size")
                elif (kind == "session_median") != bool(ref.get("derived")):
                    problems.append(f"{f}: reference {r}: derived references only as session_median")
                elif r == f:
                    problems.append(f"{f}: its own reference")
    return problems


def _angle_error_deg(measured_rad: float, label_deg: float) -> float:
    d = (math.degrees(measured_rad) - label_deg) % 180.0
    return min(d, 180.0 - d)


def _run(extractors: dict, factory: Callable, ref_file: str | None, ref_img: np.ndarray | None, frame: np.ndarray):
    """(contact or None, refused reason or None) with an extractor cached per reference."""
    try:
        if ref_file not in extractors:
            extractors[ref_file] = factory(ref_img)
        return extractors[ref_file].extract(frame), None
    except Exception as e:  # a refusal (e.g. no reference on a real sensor) reports no contact
        return None, f"{type(e).__name__}: {e}"[:200]


def _median(xs: list[float]) -> float | None:
    return round(statistics.median(xs), 2) if xs else None


def _summary(records: list[dict]) -> dict:
    contacts = [r for r in records if r["contact"]]
    empty = [r for r in records if not r["contact"]]
    errs = [r["centre_error_px"] for r in contacts if r["centre_error_px"] is not None]
    angs = [r["angle_error_deg"] for r in contacts if r["angle_error_deg"] is not None]
    found = sum(r["outcome"] == "found" for r in contacts)
    false = sum(r["outcome"] == "false_contact" for r in empty)
    counted = [r for r in contacts if r["n_reported"] is not None]
    return {
        "contacts": len(contacts),
        "found": found,
        "found_text": f"{found} of {len(contacts)}",
        "missed": sum(r["outcome"] in ("missed", "refused") for r in contacts),
        "off": sum(r["outcome"] == "off" for r in contacts),
        "centre_error_median_px": _median(errs),
        "centre_error_max_px": round(max(errs), 2) if errs else None,
        "angle_error_median_deg": _median(angs),
        "angle_error_max_deg": round(max(angs), 2) if angs else None,
        "count_correct": sum(r["n_reported"] == r["n_labelled"] for r in counted),
        "count_reported": len(counted),
        "no_contact_frames": len(empty),
        "false_contacts": false,
        "false_text": f"{false} of {len(empty)}",
        "degraded": sum(r["degraded"] for r in records),
        "refused": sum(r["outcome"] == "refused" or r["outcome"] == "refused_ok" for r in records),
    }


def measure_real_set(extractor_factory: Callable[[np.ndarray | None], Any],
                     manifest_path: str | Path | None = None) -> dict:
    """Per-sensor and overall figures of an extractor on the real-image set.

    For every real (not derived) frame, the extractor runs once per reference the frame lists
    (modes ``same_session``, ``other_session``, ``other_unit``, ``session_median``) and once
    without one (mode ``none``). A contact frame counts as found when a contact is reported
    within the label's tolerance and the result is not flagged ``degraded``; a no-contact
    frame has a false contact when any non-degraded contact is reported.

    Besides the modes, ``"with_reference"`` summarises each frame with the best reference it
    has (same session, else another session, else the session median, else another unit),
    the "with a reference frame" column of issue 15's table.

    Returns ``{"manifest", "per_sensor": {sensor: {mode: summary}}, "all": {mode: summary},
    "frames": [record, ...]}``; a summary holds ``found`` / ``contacts`` (``found_text``
    "k of n"), ``centre_error_median_px`` / ``centre_error_max_px`` (over the frames with
    a reported contact), ``angle_error_median_deg`` / ``_max_deg`` (labelled angles only),
    ``false_contacts`` / ``no_contact_frames`` (``false_text``), ``degraded``, ``refused``
    and, where the extractor reports ``n_contacts``, ``count_correct`` of ``count_reported``.
    """
    manifest, root = load_manifest(manifest_path)
    cache: dict[str, np.ndarray] = {}

    def img(f: str) -> np.ndarray:
        if f not in cache:
            cache[f] = load_image(root, f)
        return cache[f]

    extractors: dict = {}
    records: list[dict] = []
    for im in manifest["images"]:
        if im.get("derived"):
            continue
        runs: list[tuple[str, str | None]] = [(kind, r) for kind in REFERENCE_KINDS for r in im["references"].get(kind, [])]
        runs.append(("none", None))
        frame = img(im["file"])
        for mode, ref_file in runs:
            ref = img(ref_file) if ref_file is not None else None
            if ref is not None and ref.shape != frame.shape:
                continue
            contact, refused = _run(extractors, extractor_factory, ref_file, ref, frame)
            degraded = bool(getattr(contact, "degraded", False)) if contact is not None else False
            n_rep = getattr(contact, "n_contacts", None) if contact is not None else (0 if refused is None else None)
            rec = {"file": im["file"], "sensor_kind": im["sensor_kind"], "mode": mode, "reference": ref_file,
                   "contact": bool(im["contact"]), "degraded": degraded, "refused": refused,
                   "reported_uv": None if contact is None else [round(float(contact.u), 2), round(float(contact.v), 2)],
                   "centre_error_px": None, "angle_error_deg": None, "n_reported": n_rep, "n_labelled": None}
            if im["contact"]:
                lab = im["labels"]
                rec["n_labelled"] = int(lab["n_contacts"])
                if contact is None:
                    rec["outcome"] = "refused" if refused else "missed"
                else:
                    err = math.hypot(float(contact.u) - lab["centre_uv"][0], float(contact.v) - lab["centre_uv"][1])
                    rec["centre_error_px"] = round(err, 2)
                    if lab.get("angle_deg") is not None:
                        rec["angle_error_deg"] = round(_angle_error_deg(float(contact.angle_rad), lab["angle_deg"]), 2)
                    rec["outcome"] = "found" if err <= lab["tolerance_px"] and not degraded else ("degraded" if degraded else "off")
            else:
                if contact is None:
                    rec["outcome"] = "refused_ok" if refused else "ok"
                else:
                    rec["outcome"] = "degraded" if degraded else "false_contact"
            records.append(rec)

    per_sensor: dict[str, dict[str, dict]] = {}
    for sensor in sorted({r["sensor_kind"] for r in records}):
        per_sensor[sensor] = {}
        for mode in MODES:
            rs = [r for r in records if r["sensor_kind"] == sensor and r["mode"] == mode]
            if rs:
                per_sensor[sensor][mode] = _summary(rs)
    overall = {mode: _summary([r for r in records if r["mode"] == mode]) for mode in MODES
               if any(r["mode"] == mode for r in records)}
    # "with a reference": the best reference each frame has: the same session, else another session,
    # else the session median, else another unit (the no-contact frames have only the last)
    best: list[dict] = []
    for f in dict.fromkeys(r["file"] for r in records):
        rs = [r for r in records if r["file"] == f]
        for mode in ("same_session", "other_session", "session_median", "other_unit"):
            pick = [r for r in rs if r["mode"] == mode]
            if pick:
                best.append(pick[0])
                break
    overall["with_reference"] = _summary(best)
    for sensor in per_sensor:
        rs = [r for r in best if r["sensor_kind"] == sensor]
        if rs:
            per_sensor[sensor]["with_reference"] = _summary(rs)
    return {"manifest": str(root / "manifest.json"), "per_sensor": per_sensor, "all": overall, "frames": records}


def format_figures(figures: dict) -> str:
    """A plain-text table of :func:`measure_real_set`'s summaries, one row per sensor and mode."""
    head = f"{'sensor':<14}{'mode':<16}{'found':>9}{'err med/max px':>17}{'angle med/max':>15}{'false':>8}{'degr':>6}{'refused':>8}"
    lines = [head, "-" * len(head)]

    def row(sensor: str, mode: str, s: dict) -> str:
        err = f"{s['centre_error_median_px']}/{s['centre_error_max_px']}" if s["centre_error_median_px"] is not None else "-"
        ang = f"{s['angle_error_median_deg']}/{s['angle_error_max_deg']}" if s["angle_error_median_deg"] is not None else "-"
        found = s["found_text"] if s["contacts"] else "-"
        false = s["false_text"] if s["no_contact_frames"] else "-"
        return f"{sensor:<14}{mode:<16}{found:>9}{err:>17}{ang:>15}{false:>8}{s['degraded']:>6}{s['refused']:>8}"

    for sensor, modes in figures["per_sensor"].items():
        for mode, s in modes.items():
            lines.append(row(sensor, mode, s))
    for mode, s in figures["all"].items():
        lines.append(row("all", mode, s))
    return "\n".join(lines)
