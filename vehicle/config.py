"""Typed, validated configuration sections for scenario files.

Each part of the stack declares its settings once, as a frozen dataclass whose fields carry
their default, unit and valid range (`setting(...)`). `from_mapping` turns a TOML table into
that dataclass and rejects anything it cannot use with a `ConfigError` that names the file,
the key and the bad value. Defaults therefore live in exactly one place: the dataclass.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A scenario or parameter file that cannot be used; the message says where and why."""


def read_toml(path: Path, kind: str, sections: set[str]) -> dict[str, Any]:
    """A TOML document whose top-level keys are all in `sections`, or a ConfigError saying why not."""
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: {kind} file not found") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {kind} file ({exc.strerror or exc})") from exc
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: not a valid TOML file ({exc})") from exc
    unknown = sorted(set(doc) - sections)
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {', '.join(unknown)}; valid: {', '.join(sorted(sections))}")
    return doc


def setting(default: Any, doc: str, *, min: float | None = None, max: float | None = None,
            key: str | None = None, choices: tuple | None = None, length: int | None = None,
            exclusive_min: bool = False) -> Any:
    """A dataclass field with its documentation and its valid range."""
    meta = {"doc": doc, "min": min, "max": max, "key": key, "choices": choices,
            "length": length, "exclusive_min": exclusive_min}
    return dataclasses.field(default=default, metadata=meta)


def toml_key(f: dataclasses.Field) -> str:
    return f.metadata.get("key") or f.name


def from_mapping(cls: type[T], table: Mapping[str, Any] | None, where: str) -> T:
    """Build `cls` from a TOML table; unknown keys and bad values raise ConfigError."""
    table = {} if table is None else table
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    fields = {toml_key(f): f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(cls)
    values = {}
    for key, f in fields.items():
        if key in table:
            values[f.name] = _convert(table[key], hints[f.name], f, f"{where} {key}")
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def _convert(value: Any, hint: Any, f: dataclasses.Field, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        # A list takes the tuple arm (e.g. one weight or one per axis), anything else the first.
        is_list = isinstance(value, (list, tuple))
        hint = next((a for a in args if (typing.get_origin(a) is tuple) == is_list), args[0])
        origin = typing.get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        _check_range(value, f, where)
        return value
    if hint is float:
        return _number(value, f, where)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
        choices = f.metadata.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{where} = {value!r}: expected one of {', '.join(map(str, choices))}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} = {value!r}: expected a list")
        length = f.metadata.get("length")
        if length is not None and len(value) != length:
            raise ConfigError(f"{where} = {value!r}: expected {length} numbers, got {len(value)}")
        return tuple(_number(v, f, where) for v in value)
    raise ConfigError(f"{where}: unsupported setting type {hint}")


def _number(value: Any, f: dataclasses.Field, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {value!r}: expected a number")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{where} = {value!r}: expected a finite number")
    _check_range(value, f, where)
    return value


def _check_range(value: float, f: dataclasses.Field, where: str) -> None:
    lo, hi = f.metadata.get("min"), f.metadata.get("max")
    if lo is not None:
        if f.metadata.get("exclusive_min") and not value > lo:
            raise ConfigError(f"{where} = {value!r}: must be > {lo}")
        if value < lo:
            raise ConfigError(f"{where} = {value!r}: must be >= {lo}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where} = {value!r}: must be <= {hi}")
