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


#: a field whose last name part contains one of these holds a secret: its value is never shown.
SECRET_WORDS = ("token", "password", "secret", "key")


def is_secret_field(field: str) -> bool:
    """Whether the dotted ``field`` names a secret (``api.token``; not ``api.token_file``)."""
    last = field.rsplit(".", 1)[-1].lower()
    return not last.endswith(("_file", "_path", "_dir")) and any(w in last for w in SECRET_WORDS)


def shown_value(field: str, value: Any) -> Any:
    """``value`` as an error may show it: a secret's only as its length."""
    if is_secret_field(field) and value is not None:
        size = len(value) if isinstance(value, (str, bytes)) else None
        return "<hidden>" if size is None else f"<hidden, {size} characters>"
    return value


def config_error_from_validation(exc: ValidationError, file: str | Path | None = None) -> ConfigError:
    """The first problem of a pydantic ValidationError as a field-named ConfigError
    (the value of a secret field is hidden: :func:`shown_value`)."""
    err = exc.errors()[0]
    field = ".".join(str(p) for p in err.get("loc", ())) or "<root>"
    return ConfigError(field, shown_value(field, err.get("input")), err.get("msg", "invalid"), file)


def build_config(model: type[T], data: dict[str, Any] | None, file: str | Path | None = None) -> T:
    """Validate ``data`` into ``model``; raise ConfigError naming the field and file."""
    try:
        return model.model_validate(data or {})
    except ValidationError as exc:
        raise config_error_from_validation(exc, file) from None


def _check_duplicate_keys(node: yaml.Node, path: str, file: Path) -> None:
    """Refuse a mapping that gives one key twice (YAML would keep the last silently).

    Raises:
        ConfigError: naming the dotted key and both lines.
    """
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            dotted = f"{path}.{key}" if path else str(key)
            if key is not None and key != "<<":
                line = key_node.start_mark.line + 1
                if key in seen:
                    given = value_node.value if isinstance(value_node, yaml.ScalarNode) else f"<{value_node.tag}>"
                    raise ConfigError(dotted, shown_value(dotted, given), f"duplicate key: given on line {seen[key]} and again on "
                                                    f"line {line}; keep one", file)
                seen[key] = line
            _check_duplicate_keys(value_node, dotted, file)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_duplicate_keys(item, f"{path}.{i}" if path else str(i), file)


def read_yaml(path: Path) -> Any:
    """The document of a YAML text file, refusing binary files and duplicate keys.

    Raises:
        ConfigError: the file cannot be read, is not UTF-8 text, is not YAML, or repeats a key.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError("<file>", str(path), f"cannot read the config file: {exc.strerror or exc}", path) from None
    nul = raw.find(b"\x00")
    if nul >= 0:
        raise ConfigError("<file>", str(path), f"not a text file: a NUL byte at offset {nul} "
                                               "(expected a YAML text file)", path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError("<file>", str(path), f"not UTF-8 text: byte 0x{raw[exc.start]:02x} at offset "
                                               f"{exc.start} (expected a YAML text file)", path) from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        if node is not None:
            _check_duplicate_keys(node, "", path)
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError("<file>", str(path), f"not valid YAML: {exc}", path) from None


def load_config(model: type[T], path: str | Path) -> T:
    """Load a YAML file into ``model``.

    Raises:
        ConfigError: the file is missing, is not UTF-8 text, is not YAML, repeats a key, is
            not a mapping, or a field is invalid.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError("<file>", str(path), "config file does not exist", path)
    data = read_yaml(path)
    if data is not None and not isinstance(data, dict):
        raise ConfigError("<root>", type(data).__name__, "expected a mapping at the top level", path)
    return build_config(model, data, path)
