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


class _Secret(ConfigModel):
    token: str | None = Field(None, min_length=16)
    token_file: str | None = None


def test_a_short_secret_is_not_printed_in_the_error(tmp_path):
    """A too-short `token` is refused naming the field and its length, never its value."""
    p = tmp_path / "c.yaml"
    p.write_text("token: hunter2\n")
    with pytest.raises(ConfigError) as e:
        load_config(_Secret, p)
    assert e.value.field == "token" and "hunter2" not in str(e.value) and "7 characters" in str(e.value)


def test_duplicate_keys_are_refused_naming_the_key_and_lines(tmp_path):
    """A key given twice (top level or nested) is an error naming the dotted key and both lines."""
    p = tmp_path / "c.yaml"
    p.write_text("name: a\ninner:\n  rate_hz: 1\n  rate_hz: 2\n")
    with pytest.raises(ConfigError) as e:
        load_config(_Cfg, p)
    assert e.value.field == "inner.rate_hz" and "line 3" in str(e.value) and "line 4" in str(e.value)
    p.write_text("name: a\nname: b\n")
    with pytest.raises(ConfigError) as e:
        load_config(_Cfg, p)
    assert e.value.field == "name"


@pytest.mark.parametrize("data, words", [(b"\x89PNG\r\n\x1a\n\x00\x00", "NUL byte"),
                                         (b"name: \xff\xfe\n", "not UTF-8 text")])
def test_a_binary_file_is_a_clear_error(tmp_path, data, words):
    """A binary file is a ConfigError saying what it is not, with no traceback-worthy exception."""
    p = tmp_path / "c.yaml"
    p.write_bytes(data)
    with pytest.raises(ConfigError) as e:
        load_config(_Cfg, p)
    assert words in str(e.value) and str(p) in str(e.value)
