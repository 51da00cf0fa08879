"""Typed configuration: pydantic models loaded from YAML with errors naming field and file.

All project configs derive from :class:`ConfigModel` (unknown keys are refused, values are
validated at construction). :func:`load_config` reads a YAML file into one; any problem
raises :class:`~vitac.runtime.errors.ConfigError` with the dotted field name, the value,
what was expected, and the file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from vitac.runtime.errors import ConfigError

T = TypeVar("T", bound="ConfigModel")


class ConfigModel(BaseModel):
    """Base of every configuration model: strict keys, validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


def config_error_from_validation(exc: ValidationError, file: str | Path | None = None) -> ConfigError:
    """The first problem of a pydantic ValidationError as a field-named ConfigError."""
    err = exc.errors()[0]
    field = ".".join(str(p) for p in err.get("loc", ())) or "<root>"
    return ConfigError(field, err.get("input"), err.get("msg", "invalid"), file)


def build_config(model: type[T], data: dict[str, Any] | None, file: str | Path | None = None) -> T:
    """Validate ``data`` into ``model``; raise ConfigError naming the field and file."""
    try:
        return model.model_validate(data or {})
    except ValidationError as exc:
        raise config_error_from_validation(exc, file) from None


def load_config(model: type[T], path: str | Path) -> T:
    """Load a YAML file into ``model``.

    Raises:
        ConfigError: the file is missing, is not YAML, is not a mapping, or a field is invalid.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError("<file>", str(path), "config file does not exist", path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError("<file>", str(path), f"not valid YAML: {exc}", path) from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError("<root>", type(data).__name__, "expected a mapping at the top level", path)
    return build_config(model, data, path)
