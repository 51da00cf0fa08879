"""numpy arrays in msgpack: the wire encoding of the remote-policy protocol (as openpi's client).

An array travels as a msgpack map ``{"__ndarray__": True, "dtype": "<f4", "shape": [k, 16],
"data": <raw bytes, C order>}``: no pickle (nothing on the wire can run code), no schema to
compile, one ``memcpy`` each way. Object, void and complex dtypes are refused on both sides, and
a received array whose byte count disagrees with its dtype and shape is refused (never reshaped
into garbage). numpy scalars travel as plain Python numbers.
"""
from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

__all__ = ["WireFormatError", "packb", "unpackb", "MAX_ARRAY_BYTES"]

#: Largest array a message may carry [bytes] (a 4K RGB image is 25 MB).
MAX_ARRAY_BYTES = 64 << 20
_REFUSED_KINDS = "VOcMm"


class WireFormatError(ValueError):
    """A message is not valid msgpack or holds an array that cannot be decoded."""


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in _REFUSED_KINDS:
            raise WireFormatError(f"cannot send an array of dtype {obj.dtype} (numeric arrays only)")
        a = np.ascontiguousarray(obj)
        return {"__ndarray__": True, "dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}
    if isinstance(obj, np.generic):
        if obj.dtype.kind in _REFUSED_KINDS:
            raise WireFormatError(f"cannot send a scalar of dtype {obj.dtype}")
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} in a remote-policy message")


def _object_hook(obj: dict) -> Any:
    if obj.get("__ndarray__") is not True:
        return obj
    try:
        dtype = np.dtype(obj["dtype"])
        shape = tuple(int(n) for n in obj["shape"])
        data = obj["data"]
    except (KeyError, TypeError, ValueError) as exc:
        raise WireFormatError(f"malformed array entry: {exc}") from None
    if dtype.kind in _REFUSED_KINDS:
        raise WireFormatError(f"refusing an array of dtype {dtype}")
    if any(n < 0 for n in shape) or not isinstance(data, bytes):
        raise WireFormatError(f"malformed array entry: shape {shape}, data {type(data).__name__}")
    want = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if want != len(data) or want > MAX_ARRAY_BYTES:
        raise WireFormatError(f"array of {dtype} {shape} needs {want} bytes, message has {len(data)}"
                              f" (limit {MAX_ARRAY_BYTES})")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def packb(message: dict[str, Any]) -> bytes:
    """Encode a message (str keys; numpy arrays and scalars allowed anywhere) to bytes.

    Raises:
        WireFormatError: an array of a refused dtype.
    """
    return msgpack.packb(message, default=_default, use_bin_type=True)


def unpackb(data: bytes) -> dict[str, Any]:
    """Decode bytes into a message; arrays come back read-only (views of the message buffer).

    Raises:
        WireFormatError: not msgpack, not a map at the top, or a malformed array.
    """
    try:
        out = msgpack.unpackb(data, object_hook=_object_hook, raw=False, strict_map_key=True)
    except WireFormatError:
        raise
    except (msgpack.UnpackException, ValueError, TypeError) as exc:
        raise WireFormatError(f"not a msgpack message: {exc}") from None
    if not isinstance(out, dict):
        raise WireFormatError(f"expected a map at the top of the message, got {type(out).__name__}")
    return out
