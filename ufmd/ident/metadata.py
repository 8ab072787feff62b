"""What a record says about itself, in any of the formats ufmd reads: the sampling period, the
default input and output, their units, and whether the loop was open or closed.

Keys (case-sensitive; unknown keys are ignored, so a published file's own notes do no harm):

| key | value |
|---|---|
| `Ts`, `ts`, `ts_s`, `dt`, `Ts_s` | the sampling period in seconds |
| `fs`, `Fs`, `fs_hz` | the sampling frequency in hertz (Ts = 1/fs) |
| `input`, `output` | the column (or variable) of u and of y, when none is chosen |
| `units` | `name=unit` pairs, separated by commas or semicolons: `u_volts=V, y_rad=rad, tau=N m` |
| `loop` | `open` or `closed`: how the record was taken (closed-loop data get a warning) |

A text file gives them as comment lines at its top (`# ts_s = 0.01`, `% input: u`) or as
`key, value` rows before its header; a .mat or .npz file as variables (a scalar for a period,
text for the others). This is also the header a run file of the daemon carries.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable

PERIOD_NAMES = ("Ts", "ts", "ts_s", "dt", "Ts_s")
FREQUENCY_NAMES = ("fs", "Fs", "fs_hz")
LOOPS = ("open", "closed")


class DataError(ValueError):
    """A data file cannot be read as an input-output record; the message says where and why."""


@dataclass(frozen=True)
class PeriodKey:
    name: str
    frequency: bool

    def seconds(self, path: Path, value: float, where: str) -> float:
        if not (math.isfinite(value) and value > 0):
            what = "frequency > 0 Hz" if self.frequency else "period > 0 s"
            raise DataError(f"{path}: {where} = {value!r} is not a sampling {what}")
        return 1.0 / value if self.frequency else float(value)


def period_key(name: str) -> PeriodKey | None:
    if name in PERIOD_NAMES:
        return PeriodKey(name, False)
    if name in FREQUENCY_NAMES:
        return PeriodKey(name, True)
    return None


@dataclass(frozen=True)
class Metadata:
    ts_s: float | None = None
    ts_origin: str = ""
    input: str | None = None
    output: str | None = None
    units: tuple[tuple[str, str], ...] = ()
    loop: str = ""  # "open", "closed", or "" where the record does not say
    loop_origin: str = ""

    def with_period(self, ts_s: float, origin: str) -> Metadata:
        """The first period found is kept: a header line before a column's first row."""
        return self if self.ts_s is not None else replace(self, ts_s=ts_s, ts_origin=origin)

    def unit_of(self, *names: str) -> str:
        given = dict(self.units)
        return next((given[n] for n in names if n in given), "")


def metadata_of(path: Path, pairs: Iterable[tuple[str, str, str]]) -> Metadata:
    """The metadata of (key, value, where it was read) pairs; a bad value is a DataError."""
    metadata = Metadata()
    for key, value, where in pairs:
        value = value.strip().strip("\"'")
        period = period_key(key)
        if period is not None:
            try:
                number = float(value)
            except ValueError:
                raise DataError(f"{path}: {where}: {key} = '{value}' is not a number") from None
            origin = where if f"'{key}'" in where else f"{key}, {where}"
            metadata = metadata.with_period(period.seconds(path, number, f"{where}: {key}"), origin)
        elif key in ("input", "output") and value:
            metadata = replace(metadata, **{key: value})
        elif key == "units":
            metadata = replace(metadata, units=metadata.units + _units(path, value, where))
        elif key == "loop":
            if value not in LOOPS:
                raise DataError(f"{path}: {where}: loop = '{value}': expected one of {', '.join(LOOPS)}")
            metadata = replace(metadata, loop=value, loop_origin=f"the record says loop = {value} ({where})")
    return metadata


def _units(path: Path, text: str, where: str) -> tuple[tuple[str, str], ...]:
    pairs = []
    for item in re.split(r"[,;]", text):
        item = item.strip()
        if not item:
            continue
        name, sign, unit = item.partition("=")
        if not sign or not name or not unit:
            raise DataError(f"{path}: {where}: units '{text}': expected name=unit pairs, as u_volts=V, y_rad=rad")
        pairs.append((name, unit))
    return tuple(pairs)
