"""Config loading names the field, the value and the file."""
from __future__ import annotations

import pytest
from pydantic import Field

from vitac.runtime.config import ConfigModel, load_config
from vitac.runtime.errors import ConfigError


class _Inner(ConfigModel):
    rate_hz: float = Field(250.0, gt=0)


class _Cfg(ConfigModel):
    name: str = "x"
    inner: _Inner = _Inner()


def test_bad_field_names_field_and_file(tmp_path):
    """A negative nested value raises ConfigError naming `inner.rate_hz` and the file."""
    p = tmp_path / "c.yaml"
    p.write_text("inner:\n  rate_hz: -3\n")
    with pytest.raises(ConfigError) as e:
        load_config(_Cfg, p)
    assert e.value.field == "inner.rate_hz" and str(p) in str(e.value)


def test_unknown_key_refused(tmp_path):
    """An unknown key is an error, not silently ignored."""
    p = tmp_path / "c.yaml"
    p.write_text("nmae: y\n")
    with pytest.raises(ConfigError) as e:
        load_config(_Cfg, p)
    assert e.value.field == "nmae"


def test_missing_file_and_not_yaml(tmp_path):
    """A missing file and a non-mapping file are clear errors."""
    with pytest.raises(ConfigError):
        load_config(_Cfg, tmp_path / "nope.yaml")
    p = tmp_path / "l.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError):
        load_config(_Cfg, p)
