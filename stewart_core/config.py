"""Reading configuration values with their bounds stated where they are read.

In the manner of Klipper's ``config.getfloat('arm_length', above=radius)``: every value is read
through a :class:`Section`, which checks its type, finiteness and bounds and raises a
:class:`~stewart_core.errors.ConfigError` naming the field and the bound.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .errors import ConfigError


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, turning every parse or I/O failure into a ConfigError."""
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


class Section:
    """One TOML table, read field by field with explicit bounds."""

    def __init__(self, name: str, values: Mapping[str, Any] | None) -> None:
        if values is not None and not isinstance(values, Mapping):
            raise ConfigError(f"[{name}] must be a table")
        self.name = name
        self._values: Mapping[str, Any] = values or {}
        self._read: set[str] = set()

    def _raw(self, field: str, default: Any) -> Any:
        self._read.add(field)
        return self._values.get(field, default)

    def _number(self, field: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{self.name}.{field} = {value!r} must be a number")
        number = float(value)
        if not math.isfinite(number):
            raise ConfigError(f"{self.name}.{field} = {value!r} must be finite")
        return number

    def getfloat(
        self,
        field: str,
        default: float,
        *,
        above: float | None = None,
        below: float | None = None,
        minval: float | None = None,
        maxval: float | None = None,
    ) -> float:
        """A finite float; ``above``/``below`` strict bounds, ``minval``/``maxval`` inclusive."""
        value = self._number(field, self._raw(field, default))
        check_bounds(f"{self.name}.{field}", value, above, below, minval, maxval)
        return value

    def getint(
        self,
        field: str,
        default: int,
        *,
        minval: int | None = None,
        maxval: int | None = None,
    ) -> int:
        value = self._raw(field, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self.name}.{field} = {value!r} must be an integer")
        check_bounds(f"{self.name}.{field}", value, None, None, minval, maxval)
        return value

    def getstr(self, field: str, default: str, *, choices: Sequence[str] | None = None) -> str:
        value = self._raw(field, default)
        if not isinstance(value, str):
            raise ConfigError(f"{self.name}.{field} = {value!r} must be a string")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self.name}.{field} = {value!r} must be one of {list(choices)}")
        return value

    def getvector(self, field: str, default: Sequence[float], length: int) -> tuple[float, ...]:
        value = self._raw(field, default)
        if not isinstance(value, list | tuple) or len(value) != length:
            raise ConfigError(f"{self.name}.{field} = {value!r} must be a list of {length} numbers")
        return tuple(self._number(f"{field}[{i}]", v) for i, v in enumerate(value))

    def check_unknown(self) -> None:
        """Refuse fields nobody read: a typo must not silently fall back to a default."""
        unknown = sorted(set(self._values) - self._read)
        if unknown:
            raise ConfigError(f"[{self.name}] has unknown field(s): {', '.join(unknown)}")


def check_bounds(
    name: str,
    value: float,
    above: float | None = None,
    below: float | None = None,
    minval: float | None = None,
    maxval: float | None = None,
) -> None:
    """Raise ConfigError naming ``name`` and the bound ``value`` breaks, if any."""
    if not math.isfinite(value):
        raise ConfigError(f"{name} = {value!r} must be finite")
    if above is not None and not value > above:
        raise ConfigError(f"{name} = {value!r} must be > {above!r}")
    if below is not None and not value < below:
        raise ConfigError(f"{name} = {value!r} must be < {below!r}")
    if minval is not None and not value >= minval:
        raise ConfigError(f"{name} = {value!r} must be >= {minval!r}")
    if maxval is not None and not value <= maxval:
        raise ConfigError(f"{name} = {value!r} must be <= {maxval!r}")


def format_toml_value(value: Any) -> str:
    """Format a float, int, str, bool or flat list as TOML (enough for our config files)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(format_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def format_table(name: str, fields: Mapping[str, Any]) -> str:
    lines = [f"[{name}]"]
    lines += [f"{key} = {format_toml_value(value)}" for key, value in fields.items()]
    return "\n".join(lines) + "\n"


def dataclass_kwargs(
    name: str, cls: type, data: Mapping[str, Any], ignore: Sequence[str] = ()
) -> dict[str, Any]:
    """Constructor arguments for the dataclass ``cls`` from a JSON object, checked field by field.

    Fields absent from ``data`` keep the dataclass default (absent required fields are an
    error); ``float``/``int``/``str`` fields are type-checked here (``None`` allowed where the
    annotation allows it), lists become tuples; bounds are the dataclass's own business.
    Unknown keys (other than ``ignore``) are refused, naming them.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{name} must be an object, got {type(data).__name__}")
    section = Section(name, {k: v for k, v in data.items() if k not in ignore})
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.name not in section._values:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{name}.{f.name} is required")
            continue
        kind = str(f.type)
        value = section._raw(f.name, None)
        if value is None and "None" in kind:
            kwargs[f.name] = None
        elif kind.startswith("float"):
            kwargs[f.name] = section.getfloat(f.name, 0.0)
        elif kind.startswith("int"):
            kwargs[f.name] = section.getint(f.name, 0)
        elif kind.startswith("str"):
            kwargs[f.name] = section.getstr(f.name, "")
        else:
            kwargs[f.name] = _tuples(value)
    section.check_unknown()
    return kwargs


def _tuples(value: Any) -> Any:
    """Lists (of lists) as tuples, for frozen fields; anything else as is (checked later)."""
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    return value
