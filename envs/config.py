"""Frozen-dataclass configuration loaded from YAML, with unknown keys and out-of-range values rejected.

Every configurable value is a dataclass field declared with :func:`param`, which records a one-line
docstring, a unit and an allowed range. :func:`from_mapping` builds a config from a plain mapping (a parsed
YAML document), recursing into nested config dataclasses, and raises :class:`ConfigError` naming the key,
the value and what is allowed. The same mechanism serves the environments and the dock's training
configs, so every config error in the project reads the same way.

Example::

    @dataclass(frozen=True)
    class Arm:
        mass_kg: float = param(3.5, "mass of the arm segment", unit="kg", low=0.1, high=50.0)

    arm = load_config(Arm, {"mass_kg": 4.0})
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key is invalid; the message names the key, the value and the fix."""


def param(
    default: Any,
    doc: str,
    *,
    unit: str = "",
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    choices: tuple[Any, ...] | None = None,
) -> Any:
    """Declare a config field with a one-line docstring, a unit and an allowed range ``[low, high]``.

    ``low_open`` makes the lower bound exclusive (``low < value``). ``choices`` restricts the value to a set.
    Mutable defaults (dicts, lists) are not allowed: configs are frozen and hashable.
    """
    meta = {"doc": doc, "unit": unit, "low": low, "high": high, "low_open": low_open, "choices": choices}
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _is_config_class(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _check_range(key: str, value: Any, f: dataclasses.Field) -> None:
    meta = f.metadata
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"config key {key!r} = {value!r} is not one of {list(choices)}")
    low, high = meta.get("low"), meta.get("high")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"config key {key!r} = {value!r} must be a finite number")
        lo_ok = True if low is None else (value > low if meta.get("low_open") else value >= low)
        hi_ok = True if high is None else value <= high
        if not (lo_ok and hi_ok):
            lo = "-inf" if low is None else repr(low)
            hi = "inf" if high is None else repr(high)
            bracket = "(" if meta.get("low_open") else "["
            unit = f" {meta['unit']}" if meta.get("unit") else ""
            raise ConfigError(f"config key {key!r} = {value!r}{unit} is out of range {bracket}{lo}, {hi}]")


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Convert a YAML scalar to the annotated type, refusing anything that would silently change meaning."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(key, value, arg)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"config key {key!r} = {value!r} matches none of the allowed types: " + "; ".join(errors))
    if _is_config_class(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key {key!r} must be a mapping of {tp.__name__} fields, got {value!r}")
        return from_mapping(tp, value, prefix=key + ".")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {key!r} must be a list, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{key}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"config key {key!r} must have {len(args)} items, got {len(value)}: {value!r}")
        return tuple(_coerce(f"{key}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))
    if isinstance(tp, type) and issubclass(tp, __import__("enum").Enum):
        if isinstance(value, tp):
            return value
        try:
            return tp(value)
        except ValueError:
            allowed = [m.value for m in tp]
            raise ConfigError(f"config key {key!r} = {value!r} is not one of {allowed}") from None
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"config key {key!r} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {key!r} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r} must be a string, got {value!r}")
        return value
    return value


def from_mapping(cls: type[T], data: Mapping[str, Any], *, prefix: str = "") -> T:
    """Build the frozen config ``cls`` from ``data``; unknown keys and bad values raise :class:`ConfigError`."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or cls.__name__} must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(
            f"unknown config key {prefix + str(unknown[0])!r} for {cls.__name__}; "
            f"allowed keys: {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, value in data.items():
        key = prefix + name
        coerced = _coerce(key, value, hints[name])
        _check_range(key, coerced, fields[name])
        kwargs[name] = coerced
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{prefix or cls.__name__}: {exc}") from exc


def validate(cfg: Any, prefix: str = "") -> None:
    """Check every field of an already-built config (also those left at defaults or built in code)."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            validate(value, prefix + f.name + ".")
        else:
            _check_range(prefix + f.name, value, f)


def read_yaml(path: str | Path) -> Any:
    """Parse one YAML file; a syntax error becomes one :class:`ConfigError` naming the file, line and problem."""
    path = Path(path)
    try:
        with path.open(encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f", line {mark.line + 1} column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"config file {str(path)!r} is not valid YAML{where}: {problem}") from None


def load_config(cls: type[T], source: T | Mapping[str, Any] | str | Path | None = None, **overrides: Any) -> T:
    """Load ``cls`` from an instance, a mapping, a YAML file path, or ``None`` (defaults); apply overrides."""
    if source is None:
        data: dict[str, Any] = {}
    elif isinstance(source, cls):
        data = to_dict(source)
    elif isinstance(source, Mapping):
        data = dict(source)
    else:
        path = Path(source)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        loaded = read_yaml(path)
        data = {} if loaded is None else loaded
        if not isinstance(data, Mapping):
            raise ConfigError(f"config file {str(path)!r} must hold a mapping at the top level")
        data = dict(data)
    data.update(overrides)
    cfg = from_mapping(cls, data)
    validate(cfg)
    return cfg


def to_dict(cfg: Any) -> dict[str, Any]:
    """A YAML-safe dict of a config (enums by value, tuples as lists)."""
    import enum

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, enum.Enum):
            return v.value
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(cfg)


def describe(cls: type) -> str:
    """A table of a config class's fields: name, default, unit, range and docstring."""
    rows = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        default = f.default if f.default is not dataclasses.MISSING else "(nested)"
        rng = ""
        if meta.get("low") is not None or meta.get("high") is not None:
            rng = f"[{meta.get('low')}, {meta.get('high')}]"
        rows.append(f"{f.name:<28} {default!s:<12} {meta.get('unit', ''):<8} {rng:<18} {meta.get('doc', '')}")
    return "\n".join(rows)
