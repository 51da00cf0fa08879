"""The one exception base of vitac-tracing and the shared error categories.

Every error a user can cause derives from :class:`VitacError`; the CLI prints it without a
traceback and the server maps it to an HTTP status. Subclasses carry the data that explains
them (field, value, file, expected, actual). Modules may define narrower subclasses of these
categories beside the code that raises them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any


class VitacError(Exception):
    """Base of every vitac-tracing error."""


class ConfigError(VitacError):
    """A configuration value is invalid.

    Attributes:
        field: dotted field name (``controller.servo_rate_hz``).
        value: the offending value (or None when missing).
        file: the file it came from, if any.
        reason: what was expected.
    """

    def __init__(self, field: str, value: Any, reason: str, file: str | Path | None = None):
        self.field, self.value, self.reason, self.file = field, value, reason, file
        where = f" in {file}" if file else ""
        super().__init__(f"config field {field!r}{where}: {reason} (got {value!r})")


class InputError(VitacError):
    """An array or image argument has the wrong dtype, shape or values.

    Attributes:
        name: the argument name.
        expected: what was expected, in words (``uint8 (H, W, 3)``).
        actual: what was given.
    """

    def __init__(self, name: str, expected: str, actual: str):
        self.name, self.expected, self.actual = name, expected, actual
        super().__init__(f"{name}: expected {expected}, got {actual}")


class EpisodeError(VitacError):
    """An episode file is missing, truncated, foreign or malformed.

    Attributes:
        path: the file.
        reason: what is wrong with it.
    """

    def __init__(self, path: str | Path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"episode file {str(path)!r}: {reason}")


class EpisodeCorruptError(EpisodeError):
    """An episode file fails a checksum or cannot be read back (truncated, bit-flipped)."""


class EpisodeStorageError(EpisodeError):
    """An episode file cannot be written: the directory is read-only, missing or full."""


class KinematicsError(VitacError):
    """Kinematic model problems (bad URDF, unknown joint or frame, IK failure)."""


class ModelError(VitacError):
    """An exported ONNX model cannot be loaded or run (missing, foreign schema, bad metadata)."""


class SimError(VitacError):
    """The simulator was asked for something it cannot do (unknown object preset, ...)."""


class ControllerError(VitacError):
    """The tracing controller refused a request or faulted."""


def describe_array(x: Any) -> str:
    """A short description of an array-like for error messages: ``float64 (480, 640, 3)``."""
    dtype = getattr(x, "dtype", type(x).__name__)
    shape = getattr(x, "shape", None)
    return f"{dtype} {tuple(shape)}" if shape is not None else str(dtype)
