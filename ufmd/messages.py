"""The wire messages of the Zenoh interface: their schemas, encoding and validation.

Every message is a map with a schema version `v`. Payloads are msgpack; JSON text is accepted
(recognised by its first character, `{`) and given back to whoever asks in JSON, so a client with
nothing but `zenoh` and `json` can talk to the daemon. The schemas are written down in
docs/messages.md; this module is their one implementation.

Decoding never raises anything but `MessageError`, whose text is the reason the daemon sends
back: a request from the network is data to judge, not code to trust.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any, Literal, Mapping

import msgpack

from ufmd.pid import GainBounds, PidGains
from ufmd.reference import ExperimentConfig, ReferenceConfig
from ufmd.typed import ConfigError, build, number, shown

SCHEMA_VERSION = 1
MAX_TEXT_CHARS = 128

Format = Literal["msgpack", "json"]


class MessageError(ValueError):
    """A message that cannot be accepted; the text says why."""


def decode(payload: bytes, max_bytes: int) -> tuple[dict[str, Any], Format]:
    """The map in `payload` (msgpack, or JSON text starting with '{') and the format it came in."""
    if len(payload) > max_bytes:
        raise MessageError(f"payload of {len(payload)} bytes exceeds the limit of {max_bytes}")
    if payload[:1] == b"{" or payload.lstrip()[:1] == b"{":
        fmt: Format = "json"
        try:
            message = json.loads(payload.decode("utf-8"))
        except (ValueError, RecursionError) as exc:
            raise MessageError(f"malformed JSON: {_brief(exc)}") from None
    else:
        fmt = "msgpack"
        try:
            message = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        except Exception as exc:  # msgpack raises a zoo of types on garbage; all mean "malformed"
            raise MessageError(f"malformed msgpack: {_brief(exc)}") from None
    if not isinstance(message, dict):
        raise MessageError(f"expected a map, got {type(message).__name__}")
    return message, fmt


def encode(message: Mapping[str, Any], fmt: Format) -> bytes:
    if fmt == "json":
        return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
    return msgpack.packb(message, use_bin_type=True)


def content_type(fmt: Format) -> str:
    return "application/json" if fmt == "json" else "application/msgpack"


def _brief(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text if len(text) <= 120 else text[:117] + "..."


def _check_version(message: Mapping[str, Any]) -> None:
    version = message.get("v")
    if version != SCHEMA_VERSION:
        raise MessageError(f"v = {shown(version)}: this daemon speaks schema version {SCHEMA_VERSION}")


MAX_NAMES_LISTED = 8


def _check_fields(message: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(str(k) for k in set(message) - allowed)
    if unknown:
        listed = ", ".join(k if k.isidentifier() and len(k) <= 32 else shown(k) for k in unknown[:MAX_NAMES_LISTED])
        more = f" and {len(unknown) - MAX_NAMES_LISTED} more" if len(unknown) > MAX_NAMES_LISTED else ""
        raise MessageError(f"unknown field(s) {listed}{more}; allowed: {', '.join(sorted(allowed))}")


def _text(message: Mapping[str, Any], key: str) -> str:
    value = message.get(key, "")
    if not isinstance(value, str) or len(value) > MAX_TEXT_CHARS:
        raise MessageError(f"{key}: expected a string of at most {MAX_TEXT_CHARS} characters")
    return value


def _number(message: Mapping[str, Any], key: str) -> float:
    if key not in message:
        raise MessageError(f"missing field {key}")
    try:
        return number(message[key], key)
    except ConfigError as exc:
        raise MessageError(str(exc)) from None


# -- gains --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GainsRequest:
    gains: PidGains
    requester: str
    reset: bool = False  # back to the configured gains (and no persisted ones for the next start)


GAINS_FIELDS = {"v", "kp", "ki", "kd", "requester"}
GAINS_RESET_FIELDS = {"v", "requester"}


def parse_gains_request(message: Mapping[str, Any], bounds: GainBounds) -> GainsRequest:
    """A set-gains request: all three gains, finite and within the rig's bounds."""
    _check_version(message)
    _check_fields(message, GAINS_FIELDS)
    gains = PidGains(_number(message, "kp"), _number(message, "ki"), _number(message, "kd"))
    problem = bounds.violation(gains)
    if problem:
        raise MessageError(problem)
    return GainsRequest(gains, _text(message, "requester"))


def parse_gains_reset(message: Mapping[str, Any] | None, configured: PidGains, bounds: GainBounds) -> GainsRequest:
    """A request to go back to the configured gains (payload optional): judged as a set request
    for them, so that a reset passes the same checks as any other change."""
    message = {"v": SCHEMA_VERSION} if message is None else message
    _check_version(message)
    _check_fields(message, GAINS_RESET_FIELDS)
    request = parse_gains_request({**message, **gains_map(configured)}, bounds)
    return GainsRequest(request.gains, request.requester, reset=True)


def gains_map(gains: PidGains) -> dict[str, float]:
    return {"kp": gains.kp, "ki": gains.ki, "kd": gains.kd}


def gains_command(gains: PidGains, requester: str, reset: bool = False) -> dict[str, Any]:
    """What the bus passes to the control loop for an accepted gain set (or reset)."""
    return {"command": "gains", "gains": gains_map(gains), "requester": requester, "reset": reset}


def gains_reply(gains: PidGains, cycle: int, revision: int) -> dict[str, Any]:
    return {"v": SCHEMA_VERSION, "ok": True, "gains": gains_map(gains), "cycle": cycle, "revision": revision}


def rejection(reason: str, **extra: Any) -> dict[str, Any]:
    return {"v": SCHEMA_VERSION, "ok": False, "reason": reason, **extra}


# -- commands -----------------------------------------------------------------------------------

COMMANDS = ("arm", "start", "disarm", "stop", "reset", "reference", "experiment", "record")
REFERENCE_FIELDS = {"kind", "amplitude_rad", "start_s", "period_s", "frequency_hz", "offset_rad"}
EXPERIMENT_FIELDS = {f.name for f in dataclasses.fields(ExperimentConfig)}
#: The commands that take arguments: the fields they may have (`kind` they must) and what they make.
ARGUMENTS: dict[str, tuple[set[str], type]] = {
    "reference": (REFERENCE_FIELDS, ReferenceConfig), "experiment": (EXPERIMENT_FIELDS, ExperimentConfig),
}


def parse_command_request(name: str, message: Mapping[str, Any] | None) -> tuple[dict[str, Any], str]:
    """The command's arguments (the fields of `reference` and `experiment`) and the requester."""
    if name not in COMMANDS:
        raise MessageError(f"unknown command {shown(name)}; known: {', '.join(COMMANDS)}")
    if name == "record":
        return parse_record_request(message)
    fields = ARGUMENTS[name][0] if name in ARGUMENTS else set()
    if message is None:
        if fields:
            raise MessageError(f"{name}: expected a payload with at least 'kind'")
        return {}, ""
    _check_version(message)
    _check_fields(message, {"v", "requester"} | fields)
    arguments = {k: v for k, v in message.items() if k in fields}
    if fields and "kind" not in arguments:
        raise MessageError(f"{name}: missing field kind")
    return arguments, _text(message, "requester")


RECORD_FIELDS = {"v", "action", "label", "requester"}
RECORD_ACTIONS = ("start", "stop")


def parse_record_request(message: Mapping[str, Any] | None) -> tuple[dict[str, Any], str]:
    """`cmd/record`: its action (start or stop) and label, and the requester."""
    if message is None:
        raise MessageError("record: expected a payload with at least 'action' (start or stop)")
    _check_version(message)
    _check_fields(message, RECORD_FIELDS)
    if "action" not in message:
        raise MessageError("record: missing field action")
    if message["action"] not in RECORD_ACTIONS:
        raise MessageError(f"record: action = {shown(message['action'])}: expected one of {', '.join(RECORD_ACTIONS)}")
    return {"action": message["action"], "label": _text(message, "label")}, _text(message, "requester")


def command_request(name: str, arguments: Mapping[str, Any], requester: str = "") -> dict[str, Any]:
    """What the bus passes to the control loop for a command: its name and, for `reference` and
    `experiment`, the arguments as the ReferenceConfig or ExperimentConfig they make holds them
    (floats: an integer of JSON may be too large for msgpack); whether the reference or the
    excitation fits the rig's output and angle limits is judged after (the bus predicts an
    experiment on the twin; the loop, the one place that knows the active limits, judges both).
    A recording request carries its requester, whom the run's metadata names."""
    if name == "record":
        return {"command": name, "record": {**arguments, "requester": requester}}
    if name not in ARGUMENTS:
        return {"command": name}
    try:
        config = build(ARGUMENTS[name][1], arguments, name)
    except ConfigError as exc:
        raise MessageError(str(exc)) from None
    return {"command": name, name: {k: getattr(config, k) for k in arguments}}


def command_reply(ok: bool, detail: str, cycle: int, state: str) -> dict[str, Any]:
    return {"v": SCHEMA_VERSION, "ok": ok, "detail": detail, "cycle": cycle, "state": state}
