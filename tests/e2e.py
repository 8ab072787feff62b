"""Helpers for the end-to-end tests: configuration files for the daemon against an emulated
device, and the daemon's printed tracking summary read back as numbers."""

from __future__ import annotations

import contextlib
import re
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from hal_factories import can_device, serial_device
from ufmd.config import Config, parse

_SEGMENT = re.compile(
    r"^\s*(?P<start>[\d.]+)-\s*(?P<end>[\d.]+) s\s+(?P<target>[+-][\d.]+)\s+[+-][\d.]+\s+"
    r"(?P<overshoot>-|[\d.]+%)\s+(?P<sse>[\d.e+-]+) rad$"
)


@dataclass(frozen=True)
class PrintedSegment:
    start_s: float
    end_s: float
    target_rad: float
    overshoot_percent: float | None
    steady_state_error_rad: float


def printed_segments(output: str) -> list[PrintedSegment]:
    """The per-segment rows of the summary that `ufmd run` prints (ufmd.metrics.format_summary)."""
    rows = []
    for line in output.splitlines():
        match = _SEGMENT.match(line)
        if match:
            overshoot = match["overshoot"]
            rows.append(
                PrintedSegment(
                    float(match["start"]), float(match["end"]), float(match["target"]),
                    None if overshoot == "-" else float(overshoot[:-1]), float(match["sse"]),
                )
            )
    return rows


def daemon_toml(backend: str, table: dict[str, object], state_dir: str = "") -> str:
    """A configuration for `backend`, its table given, everything else the defaults (which are
    the simulated rig's too: the same model, gains and reference), but that it starts at once.
    Without a state directory (nothing written; virtual-time runs) a real-time daemon would
    stay IDLE: nothing would say how its last run ended."""
    lines = ["[daemon]", "autostart = true", f"state_dir = {_toml_value(state_dir)}", "",
             "[hal]", f'backend = "{backend}"', "", f"[{backend}]"]
    for key, value in table.items():
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, dict):  # a sub-table, e.g. [serial.ranges], inline
        return "{" + ", ".join(f"{key} = {_toml_value(item)}" for key, item in value.items()) + "}"
    return repr(value)


def daemon_config(backend: str, table: dict[str, object], extra: str = "") -> Config:
    return parse(daemon_toml(backend, table) + extra, f"<{backend} test config>")


def emulated_device(
    link: str, settings: Mapping[str, object]
) -> tuple[contextlib.AbstractContextManager, Callable[[Any], Config]]:
    """An emulated board on `link` ("serial" or "can"), in lockstep with its host, not yet
    started, and the daemon's configuration for the board once started, its driver given
    `settings` (deadlines, watchdog)."""
    if link == "serial":
        return serial_device(), lambda d: daemon_config("serial", {"port": d.port, **settings})
    return can_device(), lambda d: daemon_config("can", {"interface": "virtual", "channel": d.channel, **settings})
