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


def test_a_renamed_key_still_loads_with_a_warning_naming_the_new_one(tmp_path, caplog):
    """A robot config written before the unit suffixes (max_tcp_speed) loads into max_tcp_speed_mps."""
    from vitac.runtime.control.config import ControllerConfig

    p = tmp_path / "controller.yaml"
    p.write_text("max_tcp_speed: 0.3\nmin_tcp_separation: 0.06\n")
    with caplog.at_level("WARNING"):
        cfg = load_config(ControllerConfig, p)
    assert cfg.max_tcp_speed_mps == 0.3 and cfg.min_tcp_separation_m == 0.06
    assert "max_tcp_speed_mps" in caplog.text


def test_old_and_new_name_of_one_key_together_are_refused(tmp_path):
    """Both max_tcp_speed and max_tcp_speed_mps in one file: ConfigError naming both."""
    from vitac.runtime.control.config import ControllerConfig

    p = tmp_path / "controller.yaml"
    p.write_text("max_tcp_speed: 0.3\nmax_tcp_speed_mps: 0.2\n")
    with pytest.raises(ConfigError, match="max_tcp_speed_mps"):
        load_config(ControllerConfig, p)
