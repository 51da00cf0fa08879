"""Write a model's stop rule into its ONNX file without the ``onnx`` package: :func:`write_stop_rule`.

The stop rule (:class:`~vitac.runtime.model_metadata.StopRule`) is calibrated *after* export,
by evaluating the exported file (``vitac eval --set tactile_end_gate=G``), and on a robot
where only the torch-free runtime is installed. So this rewrites the file's top level
directly. An ONNX ``ModelProto`` is a protobuf message; its ``metadata_props`` are repeated
field 14 entries ``{1: key, 2: value}``. Every other top-level field (the graph, the opsets,
the IR version) is copied byte for byte. The two vitac entries are replaced: the schema
string and the ``vitac_metadata`` document with ``stop_rule`` changed. The result is read
back and validated before it replaces the file atomically.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from vitac.runtime.atomic_files import write_bytes_atomic
from vitac.runtime.model_metadata import (
    ModelMetadata, StopRule, metadata_props, parse_metadata_props, read_onnx_header,
)
from vitac.runtime.model_metadata import _varint  # the one wire-format reader of the package

__all__ = ["replace_metadata_props", "write_stop_rule"]

#: ``ModelProto.metadata_props``'s field number.
_METADATA_PROPS = 14


def _encode_varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _length_delimited(number: int, payload: bytes) -> bytes:
    return _encode_varint(number << 3 | 2) + _encode_varint(len(payload)) + payload


def _top_level_fields(data: bytes) -> Iterator[tuple[int, int, bytes, bytes | None]]:
    """(field number, wire type, the field's raw bytes, its payload if length-delimited)."""
    pos = 0
    while pos < len(data):
        start = pos
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        payload = None
        if wire == 0:
            _, pos = _varint(data, pos)
        elif wire == 1:
            pos += 8
        elif wire == 2:
            n, pos = _varint(data, pos)
            payload = data[pos:pos + n]
            pos += n
        elif wire == 5:
            pos += 4
        else:
            raise ValueError(f"wire type {wire} at byte {start}")
        if pos > len(data):
            raise ValueError(f"field {number} at byte {start} runs past the end")
        yield number, wire, data[start:pos], payload


def _entry_key(payload: bytes) -> str:
    """The entry's key; a repeated key field counts by its last value, as protobuf parsers read it."""
    key = ""
    for number, wire, _, value in _top_level_fields(payload):
        if number == 1 and wire == 2 and value is not None:
            key = value.decode("utf-8", "replace")
    return key


def replace_metadata_props(data: bytes, props: dict[str, str]) -> bytes:
    """``data`` (a serialised ONNX ``ModelProto``) with the ``metadata_props`` entries named in
    ``props`` replaced by ``props``' values (appended at the end); every other field kept byte for byte.

    Raises:
        ValueError: ``data`` is not a protobuf message.
    """
    kept = [raw for number, wire, raw, payload in _top_level_fields(data)
            if not (number == _METADATA_PROPS and wire == 2 and payload is not None and _entry_key(payload) in props)]
    added = [_length_delimited(_METADATA_PROPS, _length_delimited(1, k.encode()) + _length_delimited(2, v.encode()))
             for k, v in props.items()]
    return b"".join(kept + added)


def write_stop_rule(path: str | Path, rule: StopRule | None, out: str | Path | None = None) -> ModelMetadata:
    """Set (``rule``) or clear (None) the stop rule of the exported model ``path``; returns the new metadata.

    Writes ``out`` (default: ``path`` itself, through a symbolic link to the file it names, its
    permission bits kept), atomically, after reading the result back. The file is read once:
    the bytes validated are the bytes rewritten.

    Raises:
        ModelFileError: ``path`` is missing or not ONNX, the result does not read back, or the
            target cannot be written (names the file and the reason).
        UnknownSchemaError, MetadataError: ``path`` is not a vitac model (as
            :func:`~vitac.runtime.policy.load_model_metadata`).
    """
    from vitac.runtime.policy import ModelFileError, load_model_metadata

    path = Path(path)
    metadata, _ = load_model_metadata(path)
    source = path.resolve()
    try:
        original = source.read_bytes()
        header = read_onnx_header(original)
    except (OSError, ValueError) as exc:
        raise ModelFileError(path, f"cannot be read again ({exc})") from None
    metadata = parse_metadata_props(header.metadata_props, str(path))   # these bytes, not the first read's
    updated = ModelMetadata.model_validate({**metadata.model_dump(mode="json"),
                                            "stop_rule": None if rule is None else rule.model_dump(mode="json")})
    data = replace_metadata_props(original, metadata_props(updated))
    target = Path(out) if out is not None else source
    if parse_metadata_props(read_onnx_header(data).metadata_props, str(target)) != updated:
        raise ModelFileError(target, "the rewritten metadata does not read back as written")
    try:
        mode = source.stat().st_mode & 0o7777 if out is None else None
        write_bytes_atomic(target, data, mode=mode)
    except OSError as exc:
        raise ModelFileError(target, f"cannot be written ({exc.strerror or exc})") from None
    return updated
