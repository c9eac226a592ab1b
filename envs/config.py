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

import argparse
import dataclasses
import math
import os
import stat
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

#: Largest YAML file a user may hand in (configs, profiles, budgets, sweeps are a few KiB).
MAX_YAML_BYTES = 1 << 20
#: Deepest nesting of mappings and lists a YAML file may have.
MAX_YAML_DEPTH = 32
#: Largest binary file a user may hand in (an actor image: the link's limit is 64 MiB; keys are < 1 KiB).
MAX_BLOB_BYTES = 64 << 20
#: Seeds the command lines take: what numpy, torch and gymnasium all accept.
MAX_SEED = 2**32 - 1


#: Longest value an error line shows (a hostile file's value can be megabytes: the line stays readable).
MAX_SHOWN_CHARS = 80
#: Largest float taken as an integer field's value (a float beyond it has lost its units digit).
MAX_EXACT_FLOAT_INT = 2**53


def shown(value: Any, limit: int = MAX_SHOWN_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters (``…`` marks the cut), for one readable error line."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


class ConfigError(ValueError):
    """A configuration value or key is invalid; the message names the key, the value and the fix."""


class UserFileError(ConfigError):
    """A file named on a command line cannot be used (missing, a directory or FIFO, too large, not UTF-8,
    too deeply nested): one line naming the file and what to do."""


def read_user_file(path: str | Path, what: str = "file", max_bytes: int = MAX_BLOB_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` that a user named (``what``: how the message calls
    it, e.g. ``"--image"``). Never blocks: a FIFO, a device, a socket or a directory is refused, checked on the
    opened descriptor (opened non-blocking), so a file swapped for a FIFO after a check cannot hang the read.
    Raises :class:`UserFileError` (one line)."""
    name = str(path)
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise UserFileError(f"{what} {name!r} does not exist") from None
    except IsADirectoryError:
        raise UserFileError(f"{what} {name!r} is a directory, not a file") from None
    except OSError as exc:
        raise UserFileError(f"{what} {name!r} cannot be read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise UserFileError(f"{what} {name!r} is a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise UserFileError(f"{what} {name!r} is not a regular file (a FIFO, device or socket); give a file")
        if st.st_size > max_bytes:
            raise UserFileError(f"{what} {name!r} is {st.st_size} bytes, more than the {max_bytes} allowed")
        chunks, total = [], 0
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:  # it grew while we read it
                raise UserFileError(f"{what} {name!r} is more than the {max_bytes} bytes allowed")
        return b"".join(chunks)
    except OSError as exc:
        raise UserFileError(f"{what} {name!r} cannot be read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def decode_utf8(data: bytes, what: str) -> str:
    """``data`` as UTF-8 text, or :class:`UserFileError` naming the first bad byte's offset."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserFileError(f"{what} is not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r}); "
                            "save it as UTF-8") from None


def check_depth(doc: Any, what: str, max_depth: int = MAX_YAML_DEPTH) -> Any:
    """``doc`` if its mappings and lists nest at most ``max_depth`` deep (iterative: no recursion limit; each
    container visited once, so YAML aliases that share a node many times cost no more than the node)."""
    stack, seen = [(doc, 1)], set()
    while stack:
        node, depth = stack.pop()
        if not isinstance(node, (dict, list)) or id(node) in seen:
            continue
        seen.add(id(node))
        children = [*node.keys(), *node.values()] if isinstance(node, dict) else node
        if children and depth > max_depth:
            raise UserFileError(f"{what} nests more than {max_depth} levels deep; flatten it")
        stack.extend((c, depth + 1) for c in children)
    return doc


def parse_yaml_text(text: str, what: str) -> Any:
    """One YAML document from ``text``: every failure is one :class:`ConfigError` naming ``what``."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f", line {mark.line + 1} column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{what} is not valid YAML{where}: {problem}") from None
    except RecursionError:
        raise UserFileError(f"{what} nests more than {MAX_YAML_DEPTH} levels deep; flatten it") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ConfigError(f"{what} holds a value YAML cannot load: {str(exc).splitlines()[0][:120]}") from None
    return check_depth(doc, what)


def seed_arg(text: str) -> int:
    """The argparse type of every ``--seed``: an integer in [0, MAX_SEED] (what numpy, torch and gymnasium all
    take), else one line (exit 2)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= n <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"seed {n} is outside [0, {MAX_SEED}]")
    return n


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
        raise ConfigError(f"config key {key!r} = {shown(value)} is not one of {list(choices)}")
    low, high = meta.get("low"), meta.get("high")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"config key {key!r} = {shown(value)} must be a finite number")
        lo_ok = True if low is None else (value > low if meta.get("low_open") else value >= low)
        hi_ok = True if high is None else value <= high
        if not (lo_ok and hi_ok):
            lo = "-inf" if low is None else repr(low)
            hi = "inf" if high is None else repr(high)
            bracket = "(" if meta.get("low_open") else "["
            unit = f" {meta['unit']}" if meta.get("unit") else ""
            raise ConfigError(f"config key {key!r} = {shown(value)}{unit} is out of range {bracket}{lo}, {hi}]")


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
        raise ConfigError(f"config key {key!r} = {shown(value)} matches none of the allowed types: " + "; ".join(errors))
    if _is_config_class(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key {key!r} must be a mapping of {tp.__name__} fields, got {shown(value)}")
        return from_mapping(tp, value, prefix=key + ".")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {key!r} must be a list, got {shown(value)}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{key}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"config key {key!r} must have {len(args)} items, got {len(value)}: {shown(value)}")
        return tuple(_coerce(f"{key}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))
    if isinstance(tp, type) and issubclass(tp, __import__("enum").Enum):
        if isinstance(value, tp):
            return value
        try:
            return tp(value)
        except ValueError:
            allowed = [m.value for m in tp]
            raise ConfigError(f"config key {key!r} = {shown(value)} is not one of {allowed}") from None
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be true or false, got {shown(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer() and abs(value) <= MAX_EXACT_FLOAT_INT:
                return int(value)
            raise ConfigError(f"config key {key!r} must be an integer, got {shown(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {key!r} must be a number, got {shown(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r} must be a string, got {shown(value)}")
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
            f"unknown config key {shown(prefix + str(unknown[0]))} for {cls.__name__}; "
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
    """Parse one YAML file a user named: the one loader for them (:func:`read_user_file` with
    :data:`MAX_YAML_BYTES`, UTF-8, :data:`MAX_YAML_DEPTH`); every failure is one :class:`ConfigError` naming the
    file (and the line and problem of a syntax error)."""
    what = f"config file {str(path)!r}"
    return parse_yaml_text(decode_utf8(read_user_file(path, "config file", MAX_YAML_BYTES), what), what)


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
        loaded = read_yaml(path)
        if loaded is None or loaded == {}:  # an empty file is a mistake, not "all defaults" (a paper-size run)
            raise ConfigError(f"config file {str(path)!r} is empty; give at least one key (or no file for the defaults)")
        if not isinstance(loaded, Mapping):
            raise ConfigError(f"config file {str(path)!r} must hold a mapping at the top level")
        data = dict(loaded)
        try:  # the file's own values first: an override must not hide a bad value in it (a NaN it replaces)
            from_mapping(cls, data)
            cfg = from_mapping(cls, {**data, **overrides})
            validate(cfg)
        except ConfigError as exc:
            raise type(exc)(f"config file {str(path)!r}: {exc}") from None
        return cfg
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
