"""What the page may ask of the daemon, checked as the command line checks `ufmd gains` and
`ufmd cmd`, and sent through the same client calls (the same keys, so the same access control).

A page's message is `{"id": N, "op": "gains_set", "kp": .., "ki": .., "kd": ..}`,
`{"id": N, "op": "gains_reset"}` or `{"id": N, "op": "cmd", "name": "arm", "args": {...}}`
(`args` only for `reference`: its waveform fields). Whether the values suit the rig (the gain
bounds, the hub angle limits) is the daemon's to judge: its reply, accepted or rejected with
the reason, goes back to the page as it is.
"""

from __future__ import annotations

from typing import Any, Callable

from ufmd.client import Client, default_requester
from ufmd.messages import COMMANDS, REFERENCE_FIELDS
from ufmd.pid import PidGains

Request = Callable[[Client], dict[str, Any]]


class OperateError(ValueError):
    """A page's request that is not one; the text says what was wrong."""


def requester() -> str:
    """Who the daemon's audit log names: this dashboard's user and host, and that it came through it."""
    return f"{default_requester()} (dashboard)"


def parse_request(message: dict[str, Any]) -> Request:
    op = message.get("op")
    if op == "gains_set":
        values = {k: _number(message, k) for k in ("kp", "ki", "kd")}
        try:
            gains = PidGains(**values)
        except ValueError as exc:
            raise OperateError(str(exc)) from None
        return lambda client: client.set_gains(gains, requester())
    if op == "gains_reset":
        return lambda client: client.reset_gains(requester())
    if op == "cmd":
        return _command(message)
    raise OperateError(f"op = {op!r}: expected gains_set, gains_reset or cmd")


def _command(message: dict[str, Any]) -> Request:
    name = message.get("name")
    if name not in COMMANDS:
        raise OperateError(f"command {name!r}: expected one of {', '.join(COMMANDS)}")
    arguments = message.get("args") or {}
    if not isinstance(arguments, dict):
        raise OperateError("args: expected a map of reference fields")
    unknown = sorted(set(arguments) - REFERENCE_FIELDS)
    if unknown or (arguments and name != "reference"):
        raise OperateError(f"{name}: unexpected field(s) {', '.join(unknown or sorted(arguments))}")
    checked = {k: (v if k == "kind" else _number(arguments, k)) for k, v in arguments.items()}
    return lambda client: client.command(name, checked, requester())


def _number(message: dict[str, Any], key: str) -> float:
    value = message.get(key)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            raise OperateError(f"{key} = {value!r}: expected a number") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise OperateError(f"{key} = {value!r}: expected a number")
    return float(value)
