"""Configuration loading: TOML → dataclasses, errors that name the file, the key and the expectation."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from shared.config import ConfigError, load
from shared.session import ZenohSettings, zenoh_config


@dataclass
class Control:
    rate_hz: float = 500.0
    names: list[str] = field(default_factory=list)

    def validate(self) -> None:
        if not 1.0 <= self.rate_hz <= 10_000.0:
            raise ValueError(f"rate_hz: expected 1..10000 Hz, got {self.rate_hz}")


@dataclass
class Example:
    robot: str = "arm0"
    control: Control = field(default_factory=Control)


def test_defaults_file_and_overrides(tmp_path):
    assert load(Example, None).control.rate_hz == 500.0
    path = tmp_path / "site.toml"
    path.write_text('robot = "arm1"\n[control]\nrate_hz = 1000.0\n')
    cfg = load(Example, path, {"control.rate_hz": 250.0, "robot": None})
    assert cfg.robot == "arm1" and cfg.control.rate_hz == 250.0


@pytest.mark.parametrize("text, message", [
    ('[control]\nrate_hz = "fast"\n', "key 'control.rate_hz': expected float, got str 'fast'"),
    ('[control]\nrate_hz = 0.5\n', "control.rate_hz: expected 1..10000 Hz"),
    ('[control]\nrat_hz = 5.0\n', "unknown key 'control.rat_hz'"),
    ('robt = "x"\n', "unknown key 'robt'"),
    ('control = 3\n', "key 'control': expected a table"),
    ('[control\n', "not valid TOML"),
])
def test_errors_name_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load(Example, path)
    assert str(path) in str(err.value)
    assert message in str(err.value)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: no such file"):
        load(Example, tmp_path / "nope.toml")


def test_zenoh_settings_are_checked(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        zenoh_config(ZenohSettings(mode="server"))
    with pytest.raises(ValueError, match="endpoint"):
        zenoh_config(ZenohSettings(connect=["127.0.0.1:7447"]))
    with pytest.raises(ValueError, match="no such Zenoh config file"):
        zenoh_config(ZenohSettings(config_file=str(tmp_path / "missing.json5")))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ValueError, match="bad.json5: not a usable Zenoh config"):
        zenoh_config(ZenohSettings(config_file=str(bad)))
