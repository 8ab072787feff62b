"""Maps (TOML tables, JSON/msgpack requests) into typed, frozen dataclasses, from type hints.

One loader for every configuration table and every structured request, so that each part of
the system declares its settings as a frozen dataclass next to its code, and every error names
where the bad value was, the value, and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, Mapping


class ConfigError(ValueError):
    """A value that cannot be used; the message says where and why."""


def build(cls: type, table: Mapping[str, Any], where: str) -> Any:
    """An instance of dataclass `cls` from a map; `where` is "file: [section]" or the like."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(fields))}")
    values = {}
    for name, value in table.items():
        values[name] = _coerce(hints[name], value, f"{where} {name}")
    missing = sorted(
        name for name, f in fields.items()
        if name not in table and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )
    if missing:
        raise ConfigError(f"{where}: missing key(s) {', '.join(missing)}")
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _coerce(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return build(hint, value, f"{where} (table)")
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{where} = {value!r}: expected one of {', '.join(map(repr, args))}")
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where} = {value!r}: unexpected value")
    if origin is tuple:
        if not isinstance(value, list) or (args and args[-1] is not Ellipsis and len(value) != len(args)):
            expected = f"a list of {len(args)} values" if args and args[-1] is not Ellipsis else "a list"
            raise ConfigError(f"{where} = {value!r}: expected {expected}")
        item_hints = [args[0]] * len(value) if args and args[-1] is Ellipsis else list(args)
        return tuple(_coerce(h, v, f"{where}[{i}]") for i, (h, v) in enumerate(zip(item_hints, value)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} = {value!r}: expected a number")
        try:
            number = float(value)
        except OverflowError:  # an integer too large for a float
            raise ConfigError(f"{where}: expected a finite number, got an integer of {len(str(value))} digits") from None
        if not math.isfinite(number):
            raise ConfigError(f"{where} = {value!r}: expected a finite number")
        return number
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
        return value
    raise ConfigError(f"{where}: cannot read a value of type {hint!r}")  # a programming error
