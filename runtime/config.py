"""Typed configuration: pydantic models loaded from YAML with errors naming field and file.

All project configs derive from :class:`ConfigModel` (unknown keys are refused, values are
validated at construction). :func:`load_config` reads a YAML file into one; any problem
raises :class:`~vitac.runtime.errors.ConfigError` with the dotted field name, the value,
what was expected, and the file.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from vitac.runtime.errors import ConfigError

T = TypeVar("T", bound="ConfigModel")


log = logging.getLogger(__name__)


class ConfigModel(BaseModel):
    """Base of every configuration model: strict keys, validated on assignment.

    A model that renamed a key (every quantity names its unit, ``max_tcp_speed`` ->
    ``max_tcp_speed_mps``) lists ``old: new`` in :attr:`renamed_fields`: an existing file
    with the old key still loads, with a warning naming the new key; giving both is an error.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)
    renamed_fields: ClassVar[dict[str, str]] = {}

    @model_validator(mode="before")
    @classmethod
    def _read_renamed_keys(cls, data: Any) -> Any:
        if not cls.renamed_fields or not isinstance(data, dict):
            return data
        data = dict(data)
        for old, new in cls.renamed_fields.items():
            if old not in data:
                continue
            if new in data:
                raise ValueError(f"both {old!r} (the old name) and {new!r} are given; keep {new!r} only")
            log.warning("%s: the key %r is now %r (read as such; rename it in the file)", cls.__name__, old, new)
            data[new] = data.pop(old)
        return data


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
