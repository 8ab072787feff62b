"""Fuzzing every decoder: whatever the input, it decodes or raises the decoder's own error, never
OverflowError, RecursionError, KeyError, TypeError or the like; frames round-trip where an
encoder exists; and the bus answers (and audits) every request, whatever its payload.

Short form in `make test`; the long form sets UFMD_FUZZ_EXAMPLES (tests/fuzzing.py, README,
"Fuzzing").
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import msgpack
import numpy as np
import pytest
import scipy.io
from hypothesis import given
from hypothesis import strategies as st

from fuzzing import fuzz, python_recursion_limit
from ufmd import config as config_mod
from ufmd import messages
from ufmd.arx import ArxModel, ModelError
from ufmd.bus import Bus
from ufmd.bus_config import BusConfig
from ufmd.bus_link import BusLink
from ufmd.ident import data as ident_data
from ufmd.link import Link
from ufmd.messages import MessageError
from ufmd.pid import GainBounds, PidGains
from ufmd.protocol import can_frames, cobs, serial_frames
from ufmd.protocol.facts import DeviceFacts
from ufmd.protocol.messages import Command, Hello, HelloReply, ReadRequest, SampleReply, Safe
from ufmd.protocol.scaling import Scaling
from ufmd.reference import ReferenceConfig
from ufmd.telemetry import TelemetryRing
from ufmd.typed import ConfigError

REPO = Path(__file__).resolve().parents[1]
BOUNDS = GainBounds()
MAX_PAYLOAD_BYTES = BusConfig().max_payload_bytes

# -- values a request or a file may hold ------------------------------------------------------------

NASTY_NUMBERS = [10**309, -(10**309), 10**4000, 2**64, 2**63, -(2**63) - 1, 10**30, 1e308, -0.0, 5e-324,
                 math.inf, -math.inf, math.nan]
NAMES = ["v", "kp", "ki", "kd", "requester", *sorted(messages.REFERENCE_FIELDS)]
scalars = (
    st.none() | st.booleans() | st.integers() | st.floats() | st.sampled_from(NASTY_NUMBERS)
    | st.text(max_size=12) | st.sampled_from(["step", "hold", "sine", "square", "bang-bang", "", "x" * 200])
)
values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)
names = st.sampled_from(NAMES) | st.text(max_size=8)
#: Around the limits that matter: Python's recursion limit (1000) and msgpack's stack (1024).
depths = st.sampled_from([990, 1000, 1010, 1023, 1024, 1025]) | st.integers(1, 3000)


class Deep:
    """A value nested `depth` arrays deep, written straight into the payload (an encoder would
    refuse to write what a decoder must survive reading)."""

    def __init__(self, depth: int) -> None:
        self.depth = depth


def _json_fragment(value: Any) -> str:
    if isinstance(value, Deep):
        return "[" * value.depth + "1" + "]" * value.depth
    return json.dumps(value)


def _msgpack_fragment(value: Any) -> bytes:
    if isinstance(value, Deep):
        return b"\x91" * value.depth + b"\x01"
    try:
        return msgpack.packb(value, use_bin_type=True)
    except (OverflowError, ValueError):  # an integer msgpack cannot carry: send what it can
        return msgpack.packb(None)


def _payload(fields: dict[str, Any], fmt: str) -> bytes:
    if fmt == "json":
        return ("{" + ",".join(f"{json.dumps(k)}:{_json_fragment(v)}" for k, v in fields.items()) + "}").encode()
    header = bytes([0x80 | len(fields)]) if len(fields) < 16 else b"\xde" + struct.pack(">H", len(fields))
    return header + b"".join(_msgpack_fragment(k) + _msgpack_fragment(v) for k, v in fields.items())


@st.composite
def request_payloads(draw: st.DrawFn) -> bytes:
    """A request as a client might send it, or nearly: a map of known and unknown fields with
    any values (huge integers and deep nesting included), in JSON or msgpack, sometimes mutated."""
    fields = draw(st.dictionaries(names, values, max_size=6))
    if draw(st.booleans()):
        fields = {"v": messages.SCHEMA_VERSION, **fields}
    if draw(st.booleans()):
        fields[draw(st.sampled_from(NAMES))] = Deep(draw(depths))
    payload = _payload(fields, draw(st.sampled_from(["json", "msgpack"])))
    for _ in range(draw(st.sampled_from([0, 0, 0, 0, 1, 2]))):
        at = draw(st.integers(0, len(payload)))
        payload = payload[:at] + draw(st.binary(max_size=3)) + payload[at + draw(st.integers(0, 3)):]
    return payload


payloads = request_payloads() | st.binary(max_size=300)

# -- Zenoh requests: the decoding and the judging ---------------------------------------------------


def _judge(payload: bytes) -> None:
    """Every parser of the bus over one payload: MessageError, or a request fit to forward."""
    try:
        message, _ = messages.decode(payload, MAX_PAYLOAD_BYTES)
    except MessageError:
        return
    for parse in (lambda m: messages.parse_gains_request(m, BOUNDS),
                  lambda m: messages.parse_gains_reset(m, PidGains(6.0, 4.4613, 0.5), BOUNDS)):
        try:
            request = parse(message)
        except MessageError:
            continue
        assert BOUNDS.violation(request.gains) is None
    for name in (*messages.COMMANDS, "launch"):
        try:
            arguments, _ = messages.parse_command_request(name, message)
            forwarded = messages.command_request(name, arguments)
        except MessageError:
            continue
        assert msgpack.unpackb(msgpack.packb(forwarded)) == forwarded  # the link to the loop carries it
        BusLink._command({"kind": "request", "id": 1, **forwarded})  # and the loop's side takes it


@fuzz()
@given(payloads)
def test_requests_decode_or_are_refused_with_message_error(payload):
    with python_recursion_limit():
        _judge(payload)


BIG = "1" + "0" * 309  # 10**309: more than a float holds


@pytest.mark.parametrize("payload, reason", [
    (f'{{"v":1,"kp":{BIG},"ki":1,"kd":1}}'.encode(), "kp: expected a finite number, got an integer of 310 digits"),
    (f'{{"v":{BIG}}}'.encode(), "v = an integer of 310 digits: this daemon speaks schema version 1"),
    (b"\x81\xa1v" + b"\x91" * 1000 + b"\x01", "v = [[[[...]]]]: this daemon speaks schema version 1"),
    (b"\x81\xa1v" + b"\x91" * 3000 + b"\x01", "malformed msgpack"),
], ids=["json-integer-10^309", "json-version-10^309", "msgpack-1000-deep", "msgpack-3000-deep"])
def test_the_requests_found_from_outside_are_refused_with_their_reason(payload, reason):
    with pytest.raises(MessageError) as refused:
        messages.parse_gains_request(messages.decode(payload, MAX_PAYLOAD_BYTES)[0], BOUNDS)
    assert str(refused.value).startswith(reason)


def test_a_reference_goes_to_the_loop_as_floats_whatever_integers_it_came_in():
    forwarded = messages.command_request("reference", {"kind": "hold", "offset_rad": 10**30})
    assert forwarded["reference"] == {"kind": "hold", "offset_rad": 1e30}
    assert isinstance(forwarded["reference"]["offset_rad"], float)  # msgpack carries no integer >= 2**64


# -- Zenoh requests: the bus answers and audits every one ---------------------------------------------


class FakeQuery:
    """What the bus uses of a zenoh.Query; keeps the replies it was given."""

    def __init__(self, key: str, payload: bytes | None, parameters: dict[str, str]) -> None:
        self.key_expr = key
        self.payload = None if payload is None else SimpleNamespace(to_bytes=lambda: payload)
        self.parameters = parameters
        self.replies: list[tuple[str, bytes, str]] = []
        self.dropped = False

    def reply(self, key: str, payload: bytes, encoding: str) -> None:
        assert not self.dropped, "a reply after the query was dropped"
        self.replies.append((key, payload, encoding))

    def drop(self) -> None:
        self.dropped = True


class FakeSession:
    """What `Bus.declare` asks of a zenoh.Session: the queryables' callbacks, by key."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Any] = {}
        nothing = SimpleNamespace(undeclare=lambda: None, put=lambda *a, **k: None)
        self.declare_publisher = lambda key, **options: nothing
        self.liveliness = lambda: SimpleNamespace(declare_token=lambda key: nothing)

    def declare_queryable(self, key: str, callback: Any) -> Any:
        self.callbacks[key] = callback
        return SimpleNamespace(undeclare=lambda: None)

    def deliver(self, query: FakeQuery) -> None:
        key = query.key_expr
        pattern = key if key in self.callbacks else key.rsplit("/", 1)[0] + "/*"
        self.callbacks[pattern](query)


STATUS = {"state": "IDLE", "fault": "", "fault_count": 0, "cycle": 0, "t_s": 0.0, "period_s": 0.01,
          "reference": "bang-bang", "gains": {"kp": 6.0, "ki": 4.4613, "kd": 0.5}, "gains_revision": 0,
          "gains_since_cycle": 0, "output_volts": 0.0, "hal_lost": False, "changes": 0}


class BusUnderTest:
    """The real Bus, with a fake session, a real link whose far end plays the control loop
    (accepting what it is sent, as the loop's own request decoder reads it) and an audit list."""

    def __init__(self) -> None:
        self.session = FakeSession()
        self.link, theirs = Link.pair()
        self.loop_end = Link(theirs)
        self.audit: list[dict[str, Any]] = []
        worker = SimpleNamespace(audit=self.audit.append, store=SimpleNamespace(gains_path=Path("gains.json")))
        self.bus = Bus(BusConfig(), self.session, self.link, TelemetryRing(16), BOUNDS, dict(STATUS), worker)
        self.bus.declare()

    def ask(self, query: FakeQuery) -> None:
        self.session.deliver(query)
        self.bus.step()
        request = self.loop_end.receive_nowait()
        while request is not None:
            BusLink._command(request)
            self.loop_end.send({"kind": "reply", "id": request["id"], "ok": True, "detail": "", "cycle": 1,
                                "gains_revision": 1, "state": "IDLE", "reference": "bang-bang", "changes": 1})
            self.bus.step()
            request = self.loop_end.receive_nowait()

    def close(self) -> None:
        self.bus.close()
        self.link.close()
        self.loop_end.close()


@pytest.fixture(scope="module")
def bus_under_test():
    under_test = BusUnderTest()
    yield under_test
    under_test.close()


KEYS = ["gains/set", "gains/reset", "gains", "status", *(f"cmd/{name}" for name in messages.COMMANDS), "cmd/launch"]
AUDITED = {"gains/set", "gains/reset", *(f"cmd/{name}" for name in messages.COMMANDS), "cmd/launch"}


@fuzz(0.5)
@given(st.sampled_from(KEYS), st.none() | payloads, st.sampled_from([{}, {"format": "json"}]))
def test_the_bus_answers_and_audits_every_request(bus_under_test, key, payload, parameters):
    query = FakeQuery(f"ufm/rig1/{key}", payload, parameters)
    audited_before = len(bus_under_test.audit)
    with python_recursion_limit():
        bus_under_test.ask(query)
    assert len(query.replies) == 1 and query.dropped
    _, body_bytes, encoding = query.replies[0]
    body = json.loads(body_bytes) if encoding == "application/json" else msgpack.unpackb(body_bytes)
    assert body["v"] == messages.SCHEMA_VERSION
    if key == "status":
        assert body["state"] == "IDLE"  # the status map, whatever came with the query
        return
    assert isinstance(body["ok"], bool)
    if not body["ok"]:
        assert body["reason"] and len(body["reason"]) <= 1000 and "internal error" not in body["reason"]
    if payload is not None and payload.lstrip()[:1] == b"{":
        assert encoding == "application/json"  # a client that sent JSON can read the answer
    records = bus_under_test.audit[audited_before:]
    assert len(records) == (1 if key in AUDITED else 0)
    for record in records:
        json.dumps(record, allow_nan=False)  # the audit file can hold it
        assert record["result"] == ("accepted" if body["ok"] else "rejected")
