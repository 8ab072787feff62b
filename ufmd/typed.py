"""Maps (TOML tables, JSON/msgpack requests) into typed, frozen dataclasses, from type hints.

One loader for every configuration table and every structured request, so that each part of
the system declares its settings as a frozen dataclass next to its code, and every error names
where the bad value was, the value, and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import types
import typing
from typing import Any, Literal, Mapping


INT_MIN, INT_MAX = -(2**63), 2**63 - 1


class ConfigError(ValueError):
    """A value that cannot be used; the message says where and why."""


class _Shown(reprlib.Repr):
    """A repr bounded in length and depth: a value from a file or a request may be nested
    deeper than Python's recursion limit or be an integer too long to print."""

    def __init__(self) -> None:
        super().__init__()
        self.maxlevel, self.maxstring, self.maxother, self.maxlong = 3, 40, 40, 40
        self.maxlist = self.maxtuple = self.maxdict = self.maxset = 4

    def repr_int(self, x: int, level: int) -> str:
        if x.bit_length() > 64:
            return f"an integer of {digits(x)} digits"
        return repr(x)


_SHOWN = _Shown()


def shown(value: Any) -> str:
    """`value` as an error message shows it: at most a line, whatever it is."""
    return _SHOWN.repr(value)


def digits(value: int) -> int:
    """How many decimal digits `value` has, without printing it (Python refuses to print an
    integer of more than 4300 digits)."""
    count = max(1, math.floor(abs(value).bit_length() * math.log10(2)))
    return count + (abs(value) >= 10**count)


def number(value: Any, where: str) -> float:
    """`value` as a finite float, or ConfigError naming `where`: booleans, strings and integers
    too large for a float are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {shown(value)}: expected a number")
    try:
        result = float(value)
    except OverflowError:  # an integer too large for a float (JSON and TOML allow them)
        raise ConfigError(f"{where}: expected a finite number, got an integer of {digits(value)} digits") from None
    if not math.isfinite(result):
        raise ConfigError(f"{where} = {shown(value)}: expected a finite number")
    return result


def build(cls: type, table: Mapping[str, Any], where: str) -> Any:
    """An instance of dataclass `cls` from a map; `where` is "file: [section]" or the like."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {shown(table)}")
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
            raise ConfigError(f"{where} = {shown(value)}: expected one of {', '.join(map(repr, args))}")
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
        raise ConfigError(errors[0] if errors else f"{where} = {shown(value)}: unexpected value")
    if origin is tuple:
        if not isinstance(value, list) or (args and args[-1] is not Ellipsis and len(value) != len(args)):
            expected = f"a list of {len(args)} values" if args and args[-1] is not Ellipsis else "a list"
            raise ConfigError(f"{where} = {shown(value)}: expected {expected}")
        item_hints = [args[0]] * len(value) if args and args[-1] is Ellipsis else list(args)
        return tuple(_coerce(h, v, f"{where}[{i}]") for i, (h, v) in enumerate(zip(item_hints, value)))
    if hint is float:
        return number(value, where)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {shown(value)}: expected an integer")
        if not INT_MIN <= value <= INT_MAX:  # what msgpack and C carry
            raise ConfigError(f"{where} = {shown(value)}: expected an integer of at most 64 bits")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {shown(value)}: expected true or false")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {shown(value)}: expected a string")
        return value
    raise ConfigError(f"{where}: cannot read a value of type {hint!r}")  # a programming error
