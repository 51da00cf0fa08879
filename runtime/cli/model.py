"""``vitac model info MODEL.onnx [--json]`` and ``vitac model stop-rule MODEL.onnx [--set K=V ...]`` (torch-free).

``info`` reads the file's top level only (no inference session, no ``onnx`` package), validates
the schema and the ``vitac_metadata`` document like the runtime does, and prints it as a table,
or with ``--json`` as one JSON document on stdout:
``{"path", "schema", "ir_version", "opsets", "producer", "size_bytes", "metadata"}``.

``stop-rule`` prints the stop rule the model carries (:class:`~vitac.runtime.model_metadata.StopRule`)
or, with ``--set`` / ``--clear``, writes it into the file (or ``--out``), atomically; the
controller then uses it unless its configuration sets the field (docs/controller.md).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from vitac.runtime.errors import InputError
from vitac.runtime.model_metadata import SCHEMA_KEY, ModelMetadata, StopRule
from vitac.runtime.policy import load_model_metadata

__all__ = ["add_arguments", "run", "info_document", "info_table"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    info = sub.add_parser("info", help="print the metadata of an exported ONNX model")
    info.add_argument("model", type=Path, help="the .onnx file written by `vitac export`")
    info.add_argument("--json", action="store_true", help="one JSON document on stdout")
    rule = sub.add_parser("stop-rule", help="print or set the stop rule an exported model carries")
    rule.add_argument("model", type=Path, help="the .onnx file written by `vitac export`")
    rule.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                      help=f"one of {', '.join(StopRule.SETTINGS)} (a number, or null to drop it), e.g. "
                           "tactile_end_gate=0.8; the other fields are kept")
    rule.add_argument("--note", default=None, help="how the values were chosen (stored as calibrated_on)")
    rule.add_argument("--clear", action="store_true", help="remove the stop rule")
    rule.add_argument("--out", type=Path, default=None, help="write a copy here instead of changing MODEL")


def info_document(path: Path) -> dict[str, Any]:
    """The ``--json`` document of ``path``.

    Raises:
        ModelFileError, UnknownSchemaError, MetadataError: as :meth:`OnnxPolicy.load`.
    """
    metadata, header = load_model_metadata(path)
    return {"path": str(path), "schema": header.metadata_props[SCHEMA_KEY], "ir_version": header.ir_version,
            "opsets": header.opsets, "producer": header.producer, "size_bytes": path.stat().st_size,
            "metadata": metadata.model_dump(mode="json")}


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v, separators=(",", ":"))
    return str(v)


def _quantization_rows(ex: Any) -> list[tuple[str, str]]:
    """The int8 record (``export.quantization``): kind, weight width, the CPUs it is made for."""
    if ex.precision != "int8":
        return []
    q = ex.quantization
    if q is None:
        return [("int8", "weight width not recorded (an export before the record: 8-bit weights unless "
                         "--reduce-range; taken as 8-bit)")]
    return [("int8", f"{q.kind}, {q.activations} activations, {q.weights} weights, {q.weight_bits}-bit "
                     f"(ops {q.ops}, {q.calibration_frames} calibration frames)"),
            ("int8 targets", q.targets)]


def info_table(doc: dict[str, Any]) -> str:
    """Human-readable table of an :func:`info_document`."""
    md = ModelMetadata.model_validate(doc["metadata"])
    ex = md.export
    rows = [
        ("file", f"{doc['path']} ({doc['size_bytes'] / 1e6:.1f} MB)"),
        ("schema", doc["schema"]),
        ("onnx", f"IR {doc['ir_version']}, opsets {doc['opsets']}, producer {doc['producer']}"),
        ("precision", f"{ex.precision} (batch {ex.batch}, exporter {ex.exporter}, torch {ex.torch})"),
        *_quantization_rows(ex),
        ("created", f"{ex.created} from {ex.source}"),
        ("code", f"vitac {md.code_version.vitac}, commit {md.code_version.git_commit}"
                 f"{' (dirty)' if md.code_version.git_dirty else ''}"),
        ("dataset", str(md.dataset_fingerprint)),
        ("fps [Hz]", _fmt(md.fps)),
        ("chunk_size", str(md.chunk_size)),
        ("state_space", md.state_space),
        ("stop rule", _describe_rule(md.stop_rule)),
    ]
    for cam, c in md.cameras.items():
        pre = c.preprocessing
        rows.append((f"camera {cam}", f"{c.width}x{c.height} RGB uint8; crop {pre.get('crop')}, "
                                      f"resize {pre.get('size')} ({pre.get('interpolation')})"
                                      + ("; the run's first frame beside each frame" if pre.get("start_frame") else "")))
    for precision, report in (ex.verification or {}).items():
        for source, errs in report.items():
            if isinstance(errs, dict):
                parts = [f"{out} max_abs {e['max_abs']:.3g} mean_abs {e['mean_abs']:.3g}"
                         for out, e in errs.items() if isinstance(e, dict)]
                rows.append((f"verify {precision} {source}", f"n={errs.get('n')}: " + "; ".join(parts)))
        if isinstance(report, dict) and "ok" in report:
            rows.append((f"verify {precision}", "passed" if report["ok"] else "FAILED (exported with errors)"))
    for key in sorted(md.policy_config):
        rows.append((f"policy.{key}", _fmt(md.policy_config[key])))
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    n = md.normalisation
    lines += ["", f"{'element':<16} {'state mean':>12} {'state std':>12} {'action mean':>12} {'action std':>12}"]
    for i, name in enumerate(md.state_names):
        lines.append(f"{name:<16} {n.state_mean[i]:>12.5g} {n.state_std[i]:>12.5g} "
                     f"{n.action_mean[i]:>12.5g} {n.action_std[i]:>12.5g}")
    return "\n".join(lines)


def parse_stop_settings(settings: list[str], current: StopRule | None, note: str | None) -> StopRule:
    """``KEY=VALUE`` strings over ``current``'s fields (``null`` drops one).

    ``note`` becomes ``calibrated_on``; without one, a change of values drops the old note
    (it described the values it came with).

    Raises:
        InputError: a malformed entry, an unknown key or a value that is not a number.
        pydantic.ValidationError: a value out of its field's range.
    """
    fields = current.model_dump() if current is not None else {}
    for item in settings:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise InputError("--set", "KEY=VALUE", repr(item))
        if key not in StopRule.SETTINGS:
            raise InputError("--set", f"a key among {', '.join(StopRule.SETTINGS)}", repr(key))
        if value.strip().lower() in ("null", "none", ""):
            fields[key] = None
            continue
        try:
            fields[key] = float(value)
        except ValueError:
            raise InputError(f"--set {key}", "a number or null", repr(value)) from None
    if note is not None:
        fields["calibrated_on"] = note
    elif current is not None and any(fields.get(k) != getattr(current, k) for k in StopRule.SETTINGS):
        fields["calibrated_on"] = None
    return StopRule.model_validate(fields)


def _describe_rule(rule: StopRule | None) -> str:
    if rule is None or not rule.settings():
        return "none (the controller's own settings)"
    text = ", ".join(f"{k} {v:g}" for k, v in rule.settings().items())
    return text + (f" ({rule.calibrated_on})" if rule.calibrated_on else "")


def _run_stop_rule(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from vitac.runtime.model_stop_rule import write_stop_rule
    from vitac.runtime.policy import load_model_metadata

    metadata, _ = load_model_metadata(args.model)
    if not (args.settings or args.clear or args.note is not None):
        print(_describe_rule(metadata.stop_rule))
        return 0
    if args.clear and (args.settings or args.note is not None):
        raise InputError("--clear", "--clear alone (it removes the values and the note)",
                         "--clear with --set or --note")
    if args.clear and metadata.stop_rule is None and args.out is None:
        print(f"{args.model}: no stop rule; nothing written")
        return 0
    try:
        rule = None if args.clear else parse_stop_settings(args.settings, metadata.stop_rule, args.note)
    except ValidationError as exc:
        err = exc.errors()[0]
        expected = str(err["msg"]).replace("Input should be ", "a value ")
        raise InputError(f"--set {err['loc'][0]}", expected, repr(err.get("input"))) from None
    written = write_stop_rule(args.model, rule, args.out)
    print(f"wrote {args.out or args.model}: stop rule {_describe_rule(written.stop_rule)}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.action == "stop-rule":
        return _run_stop_rule(args)
    doc = info_document(args.model)
    if args.json:
        print(json.dumps(doc))
    else:
        print(info_table(doc))
    return 0
