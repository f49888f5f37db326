"""Configuration: TOML files → dataclasses, overridable by CLI flags.

Errors name the file, the key and what was expected, e.g.::

    site.toml: key 'control.rate_hz': expected float, got str 'fast'
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path
from collections.abc import Iterable
from typing import Any, TypeVar

import dacite

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or value that cannot be used; the message says where and why."""


_DACITE = dacite.Config(strict=True, cast=[tuple])


def from_dict(cls: type[T], data: dict[str, Any], origin: str = "<config>") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types raise ConfigError."""
    _refuse_unknown_keys(cls, data, origin)
    try:
        obj = dacite.from_dict(cls, data, config=_DACITE)
    except dacite.WrongTypeError as exc:
        raise ConfigError(
            f"{origin}: key '{exc.field_path}': expected {_type_name(exc.field_type)}, "
            f"got {type(exc.value).__name__} {exc.value!r}"
        ) from None
    except dacite.MissingValueError as exc:
        raise ConfigError(f"{origin}: missing key '{exc.field_path}'") from None
    except dacite.DaciteError as exc:
        raise ConfigError(f"{origin}: {exc}") from None
    _check(obj, origin)
    return obj


def load(cls: type[T], path: str | Path | None, overrides: dict[str, Any] | None = None) -> T:
    """Read ``cls`` from TOML file ``path`` (None → defaults), then apply dotted ``overrides``.

    ``overrides`` maps dotted keys (``"control.rate_hz"``) to values; ``None`` values are
    skipped so that unset CLI flags keep the file's value.
    """
    origin = str(path) if path is not None else "<defaults>"
    data = read_toml(path) if path is not None else {}
    for dotted, value in (overrides or {}).items():
        if value is None:
            continue
        node = data
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return from_dict(cls, data, origin)


def read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML file ``path`` as a dict; ConfigError naming the file if it cannot be read."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def require_positive(obj: Any, *names: str) -> None:
    """For a dataclass's ``validate()``: raise ValueError naming the first field not > 0."""
    for name in names:
        if not getattr(obj, name) > 0:
            raise ValueError(f"{name}: must be > 0, got {getattr(obj, name)}")


def require_choice(name: str, value: Any, choices: Iterable[str]) -> None:
    """For a dataclass's ``validate()``: raise ValueError naming field ``name`` if ``value`` is not
    one of ``choices`` (an enum's members, or a tuple of names)."""
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"{name}: expected one of {', '.join(choices)}, got {value!r}")


def _refuse_unknown_keys(cls: type, data: Any, origin: str, prefix: str = "") -> None:
    """Name the first key that ``cls`` (or a nested dataclass of it) does not have; a key in the
    class's ``moved`` (a ``ClassVar`` mapping an old section to its new place, a dotted path from the top) is refused
    with where it went."""
    if not isinstance(data, dict):
        return
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    moved = getattr(cls, "moved", {})
    for key, value in data.items():
        if key in moved:
            raise ConfigError(f"{origin}: section [{prefix}{key}] has moved to [{moved[key]}] (the same keys): "
                              "rename it")
        if key not in names:
            where = f"section '{prefix[:-1]}'" if prefix else "top level"
            raise ConfigError(
                f"{origin}: unknown key '{prefix}{key}' ({where} has: {', '.join(names)})"
            )
        if dataclasses.is_dataclass(hints[key]):
            if not isinstance(value, dict):
                raise ConfigError(f"{origin}: key '{prefix}{key}': expected a table, got {value!r}")
            _refuse_unknown_keys(hints[key], value, origin, f"{prefix}{key}.")


def _check(obj: Any, origin: str, prefix: str = "") -> None:
    """Run each dataclass's ``validate()`` (if any), turning ValueError into ConfigError."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            _check(value, origin, f"{prefix}{f.name}.")
    check = getattr(obj, "validate", None)
    if check is not None:
        try:
            check()
        except ValueError as exc:
            raise ConfigError(f"{origin}: {prefix}{exc}") from None


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))
