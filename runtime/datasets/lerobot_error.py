"""The error of the LeRobot dataset code, and the lazy import of its optional extra (pyarrow)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from vitac.runtime.errors import VitacError

__all__ = ["LeRobotFormatError", "require_pyarrow"]


class LeRobotFormatError(VitacError):
    """A LeRobot dataset (or a part of one) does not have the v3.0 layout, or cannot be written.

    Attributes:
        path: the file or directory. field: what in it (a key, a column, a stream property).
        expected, actual: in words.
    """

    def __init__(self, path: str | Path, field: str, expected: str, actual: str):
        self.path, self.field, self.expected, self.actual = Path(path), field, expected, actual
        super().__init__(f"LeRobot dataset file {str(path)!r}: {field}: expected {expected}, got {actual}")


def require_pyarrow() -> Any:
    """``pyarrow`` (imported here, lazily: it is an optional extra).

    Raises:
        LeRobotFormatError: pyarrow is not installed (names the extra to install).
    """
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401  (the submodule the callers use)
    except ImportError:
        raise LeRobotFormatError("pyarrow", "import", "pyarrow installed (`pip install vitac-tracing[datasets]`)",
                                 "not installed") from None
    return pyarrow
