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
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterator

import msgpack
import numpy as np
import pytest
import scipy.io
from hypothesis import given
from hypothesis import strategies as st

from fuzzing import MUTANTS, count, fuzz, inputs, python_recursion_limit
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
    max_leaves=6,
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
seeds = st.integers(0, 2**32 - 1)  # of the mutants of an input (fuzzing.inputs)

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
@given(payloads, seeds)
def test_requests_decode_or_are_refused_with_message_error(payload, seed):
    with python_recursion_limit():
        for each in inputs("Zenoh request payloads (decode and every parser)", payload, seed):
            _judge(each)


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
@given(st.sampled_from(KEYS), st.none() | payloads, seeds, st.sampled_from([{}, {"format": "json"}]))
def test_the_bus_answers_and_audits_every_request(bus_under_test, key, payload, seed, parameters):
    asked = [None] if payload is None else inputs("Zenoh requests through the bus", payload, seed)
    for each in asked:
        _check_answered(bus_under_test, key, each, parameters)


def _check_answered(bus_under_test: BusUnderTest, key: str, payload: bytes | None, parameters: dict) -> None:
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


# -- serial frames ------------------------------------------------------------------------------

u8, u16, u32 = st.integers(0, 2**8 - 1), st.integers(0, 2**16 - 1), st.integers(0, 2**32 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
device_facts = st.builds(DeviceFacts, u32, u8, u8, i16, i16, u16, u32)
device_messages = st.one_of(
    st.builds(Hello, u8, u16), st.builds(ReadRequest, u8), st.builds(Command, u8, u16), st.builds(Safe, u8),
    st.builds(SampleReply, u8, u8, u8, u32, i16, u32), st.builds(HelloReply, u8, u16, device_facts, u32, u32),
)


def _check_handshake(reply: HelloReply) -> None:
    """What a driver does with a handshake reply: facts with no problems must scale."""
    if not reply.facts.problems():
        scaling = Scaling(reply.facts)
        assert math.isfinite(scaling.dac_volts(reply.facts.dac_safe_code)) and scaling.counts_per_rad > 0


@fuzz()
@given(st.lists(device_messages | st.binary(max_size=40), max_size=6), st.integers(1, 40), seeds)
def test_a_serial_stream_yields_its_frames_whole_or_frame_errors_only(parts, chunk, seed):
    """Frames and garbage in any order and any chunking: the splitter and the decoder raise
    FrameError only, every valid frame comes out as it was sent, and nothing with a bad CRC passes."""
    sent = [part for part in parts if not isinstance(part, bytes)]
    stream = b"".join(b"\x00" + serial_frames.encode(p) if not isinstance(p, bytes) else p for p in parts) + b"\x00"
    with python_recursion_limit():
        streams = inputs("serial byte streams (splitter and frame decoder)", stream, seed)
        received = _received(next(streams), chunk)
        assert [m for m in received if m in sent] == sent  # each sent frame whole, in order (garbage may add some)
        for damaged in streams:
            _received(damaged, chunk)


def _received(stream: bytes, chunk: int) -> list[Any]:
    """The messages a driver gets from `stream` fed `chunk` bytes at a time; each one checked."""
    splitter = serial_frames.FrameSplitter()
    received = []
    for start in range(0, len(stream), chunk):
        splitter.feed(stream[start:start + chunk])
        while True:
            try:
                encoded = splitter.next_frame()
            except serial_frames.FrameError:
                continue
            if encoded is None:
                break
            try:
                message = serial_frames.decode(encoded)
            except serial_frames.FrameError:
                continue
            assert serial_frames.encode(message)[:-1] == encoded  # a good CRC, and canonical
            if isinstance(message, HelloReply):
                _check_handshake(message)
            received.append(message)
    return received


@fuzz()
@given(st.binary(max_size=40), seeds)
def test_every_decoding_step_raises_frame_error_only(data, seed):
    for each in inputs("serial frames (each decoding step, COBS)", data, seed):
        _check_decoding_steps(each)


def _check_decoding_steps(data: bytes) -> None:
    for step in (serial_frames.decode, serial_frames.unframe, serial_frames.unseal, serial_frames.unpack):
        try:
            step(data)
        except serial_frames.FrameError:
            pass
    try:
        decoded = cobs.decode(data)
    except cobs.CobsError:
        return
    assert cobs.decode(cobs.encode(decoded)) == decoded


@fuzz()
@given(device_messages)
def test_serial_frames_round_trip(message):
    count("serial frames (round trips)")
    wire = serial_frames.encode(message)
    assert wire.count(0) == 1 and len(wire) - 1 <= serial_frames.MAX_ENCODED_BYTES
    assert serial_frames.decode(wire[:-1]) == message


@fuzz()
@given(device_messages, st.integers(-(2**40), 2**40))
def test_out_of_range_fields_raise_the_encoders_errors_only(message, value):
    """A field that does not fit its wire type: FrameError or CanProtocolError, never struct.error."""
    count("serial and CAN encoders (fields out of range)")
    field = next(iter(f for f in message.__slots__ if f != "facts"))
    changed = type(message)(**{f: getattr(message, f) for f in message.__slots__} | {field: value})
    for encode, error in ((serial_frames.encode, serial_frames.FrameError),
                          (lambda m: can_frames.encode(m, can_frames.CanIds(1)), can_frames.CanProtocolError)):
        try:
            encode(changed)
        except error:
            pass


# -- CAN frames ---------------------------------------------------------------------------------

node_ids = st.integers(1, 127)


def _reassembled(frames: list[tuple[int, bytes]], ids: can_frames.CanIds) -> list[Any]:
    samples, replies = can_frames.SampleAssembler(), can_frames.HelloReplyAssembler()
    out = []
    for arbitration_id, data in frames:
        part = can_frames.decode(arbitration_id, data, ids)
        if isinstance(part, (can_frames.FeedbackA, can_frames.FeedbackB)):
            part = samples.add(part)
        elif isinstance(part, can_frames.InfoPage):
            part = replies.add(part)
        if part is not None:
            out.append(part)
    return out


def _frame_of(part: Any, ids: can_frames.CanIds) -> tuple[int, bytes]:
    """The frame that carries `part` (a half of a sample is sent with the other half zero)."""
    if isinstance(part, can_frames.FeedbackA):
        return can_frames.encode(SampleReply(part.seq, part.command_seq, part.status, part.counts, 0, 0), ids)[0]
    if isinstance(part, can_frames.FeedbackB):
        return can_frames.encode(SampleReply(part.seq, 0, 0, 0, part.accel_code, part.t_us), ids)[1]
    return can_frames.encode(part, ids)[0]


@fuzz()
@given(device_messages, node_ids)
def test_can_messages_round_trip_through_their_frames(message, node_id):
    count("CAN frames (round trips)")
    ids = can_frames.CanIds(node_id)
    frames = can_frames.encode(message, ids)
    assert all(len(data) <= 8 and 0 <= arbitration_id < 0x800 for arbitration_id, data in frames)
    assert _reassembled(frames, ids) == [message]


@fuzz()
@given(st.lists(st.tuples(st.integers(0, 0x7FF) | st.integers(0, 2**29 - 1), st.binary(max_size=9)), max_size=12),
       node_ids)
def test_arbitrary_can_frames_raise_can_protocol_error_only(frames, node_id):
    """Any frames, of any node, in any order: parts, None or CanProtocolError; the assemblers
    take whatever parts come and give whole messages."""
    ids = can_frames.CanIds(node_id)
    samples, replies = can_frames.SampleAssembler(), can_frames.HelloReplyAssembler()
    with python_recursion_limit():
        for arbitration_id, data in frames:
            count("CAN frames (decoder and assemblers)")
            try:
                part = can_frames.decode(arbitration_id, data, ids)
            except can_frames.CanProtocolError:
                continue
            if part is not None and not isinstance(part, can_frames.InfoPage):
                assert _frame_of(part, ids) == (arbitration_id, data)  # the only layout of its identifier
            if isinstance(part, (can_frames.FeedbackA, can_frames.FeedbackB)):
                sample = samples.add(part)
                assert sample is None or sample.seq == part.seq
            elif isinstance(part, can_frames.InfoPage):
                reply = replies.add(part)
                if reply is not None:
                    _check_handshake(reply)


# -- configuration files ----------------------------------------------------------------------------

SHIPPED_CONFIGS = sorted((REPO / "systemd").glob("*.toml"))


def _table_keys() -> dict[str, list[str]]:
    """Every table a configuration may have and its keys, from the dataclasses that read them."""
    import dataclasses
    import typing

    from ufmd.hal import backend_class

    hints = typing.get_type_hints(config_mod.Config)
    tables = {name: hints[name] for name in config_mod._SECTIONS}
    tables |= {name: backend_class(name).config_type for name in ("sim", "serial", "can")}
    keys = {name: [f.name for f in dataclasses.fields(cls)] for name, cls in tables.items()}
    keys |= {f"{name}.ranges": keys["sim"][:5] for name in ("serial", "can")}
    return keys


TABLE_KEYS = _table_keys()


def _toml_value(value: Any) -> str:
    if isinstance(value, Deep):
        return "[" * value.depth + "]" * value.depth
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if value != value else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    if value is None:
        return '""'
    return json.dumps(value) if isinstance(value, str) else str(value)


@st.composite
def configuration_texts(draw: st.DrawFn) -> str:
    """A configuration as an operator might write one, or nearly: known tables and keys (and
    some unknown), any values, sometimes a shipped file with bytes changed."""
    if draw(st.integers(0, 3)) == 0:
        text = draw(st.sampled_from(SHIPPED_CONFIGS)).read_text()
        for _ in range(draw(st.integers(1, 4))):
            at = draw(st.integers(0, len(text)))
            text = text[:at] + draw(st.text(max_size=4)) + text[at + draw(st.integers(0, 4)):]
        return text
    lines = []
    for table in draw(st.lists(st.sampled_from(sorted(TABLE_KEYS)) | st.text(max_size=6), max_size=4, unique=True)):
        lines.append(f"[{json.dumps(table) if '.' not in table else table}]")
        keys = st.sampled_from(TABLE_KEYS.get(table, ["x"])) | st.text(max_size=6)
        for key, value in draw(st.dictionaries(keys, values | depths.map(Deep), max_size=4)).items():
            lines.append(f"{json.dumps(key)} = {_toml_value(value)}")
    return "\n".join(lines)


def _texts(decoder: str, text: str, seed: int) -> Iterator[str]:
    """`text` and its mutants, as text (a byte that is not UTF-8 is the file reader's to refuse)."""
    for each in inputs(decoder, text.encode(), seed):
        yield each.decode("utf-8", errors="replace")


@fuzz(0.5)
@given(configuration_texts() | st.text(max_size=200), seeds)
def test_configuration_files_load_or_raise_config_error(text, seed):
    with python_recursion_limit():
        for each in _texts("configuration files (daemon and drivers)", text, seed):
            _check_configuration(each)


def _check_configuration(text: str) -> None:
    try:
        config = config_mod.parse(text, "fuzz.toml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.toml")  # names the file
        return
    sent = msgpack.unpackb(msgpack.packb(config_mod.to_data(config)))  # as the bus process receives it
    assert config_mod.from_data(sent, "again") == config


def test_the_configurations_the_long_run_found_are_refused_or_reach_the_bus_process():
    with pytest.raises(ConfigError, match=r"\[can\] node_id = an integer of 24 digits: expected an integer of at most 64"):
        config_mod.parse("[can]\nnode_id = 100000000000000000000000", "fuzz.toml")  # an unused backend's table
    config = config_mod.parse(f"[sim]\naccel_noise_mps2 = 1{'0' * 30}", "fuzz.toml")
    sent = msgpack.unpackb(msgpack.packb(config_mod.to_data(config)))  # OverflowError before
    assert sent["sim"]["accel_noise_mps2"] == 1e30


@fuzz()
@given(st.dictionaries(st.sampled_from(["name", "source", "ts_s", "nk", "a", "b"]) | st.text(max_size=4),
                       values | depths.map(Deep), max_size=6) | st.text(max_size=100).map(lambda t: {"x": t}), seeds)
def test_model_files_load_or_raise_model_error(fields, seed):
    text = "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in fields.items())
    with python_recursion_limit():
        for each in _texts("model files (ARX)", text, seed):
            try:
                model = ArxModel.from_toml(each, "model.toml")
            except ModelError:
                continue
            assert ArxModel.from_toml(model.to_toml(), "again") == model


# -- data files read by identification ----------------------------------------------------------------

cells = st.floats(allow_nan=True) .map(repr) | st.integers().map(str) | st.sampled_from(["t", "u", "y", "time", "", "nan",
                                                                                          "1e999", "-", "x"])
columns = st.sampled_from(["u", "y", "t", "time", "Ts"]) | st.integers(-2, 4)


@st.composite
def text_records(draw: st.DrawFn) -> bytes:
    delimiter = draw(st.sampled_from([",", ";", "\t", " ", "  "]))
    rows = draw(st.lists(st.lists(cells, min_size=1, max_size=4), max_size=8))
    text = "\n".join(delimiter.join(row) for row in rows)
    return (draw(st.sampled_from(["", "\ufeff", "# comment\n", "%\n"])) + text).encode()


arrays = st.sampled_from([(1,), (5,), (2, 5), (5, 3), (1, 1), (0,), (3, 0)]).flatmap(
    lambda shape: st.sampled_from(["float64", "int16", "uint8", "complex128"]).map(
        lambda dtype: np.arange(math.prod(shape), dtype=dtype).reshape(shape) * (1.5 if dtype == "float64" else 1)))
variables = st.dictionaries(st.sampled_from(["u", "y", "t", "Ts", "dt", "data", "m"]), arrays | st.just("text"),
                            max_size=4)


def _container(variables: dict[str, Any], suffix: str) -> bytes:
    import io

    buffer = io.BytesIO()
    if suffix == ".mat":
        scipy.io.savemat(buffer, variables)
    else:
        np.savez(buffer, **{k: np.asarray(v) for k, v in variables.items()})
    return buffer.getvalue()


@st.composite
def data_files(draw: st.DrawFn) -> tuple[str, bytes]:
    suffix = draw(st.sampled_from([".csv", ".dat", ".mat", ".npz"]))
    if suffix in (".csv", ".dat"):
        content = draw(text_records() | st.binary(max_size=40))
    elif suffix == ".mat":  # whole or cut short: a damaged one may crash the process (MAT_SEGFAULT)
        content = _container(draw(variables), suffix) if draw(st.integers(0, 4)) else draw(st.binary(max_size=40))
        content = content[:draw(st.integers(0, len(content)))] if draw(st.booleans()) else content
    else:
        content = _container(draw(variables), suffix) if draw(st.integers(0, 4)) else draw(st.binary(max_size=40))
    return suffix, content


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-data")


def _truncated_mat() -> bytes:
    return _container({"u": np.arange(5.0), "y": np.arange(5.0)}, ".mat")[:20]


def _npz_of_unknown_compression() -> bytes:
    """An .npz whose first member says it is compressed by a method zipfile does not know."""
    archive = bytearray(_container({"u": np.arange(5.0), "y": np.arange(5.0)}, ".npz"))
    member = archive.index(b"PK\x01\x02")  # its entry in the central directory
    archive[member + 10:member + 12] = (1).to_bytes(2, "little")  # method 1: "shrunk"
    return bytes(archive)


#: Crashes of the readers that this fuzzing found, each now a DataError: (the exception it was,
#: file suffix) → a file that showed it.
READER_CRASHES_FOUND = {
    (EOFError, ".npz"): b"",  # np.load of an empty file
    (IndexError, ".mat"): _truncated_mat(),  # scipy.io.loadmat of a header cut short
    (NotImplementedError, ".npz"): _npz_of_unknown_compression(),  # zipfile, under np.load
}


#: A damaged MAT file on which scipy.io.loadmat (scipy 1.17.1) dies of SIGSEGV, found by fuzzing
#: (a byte-mutated savemat output, cut to what still crashes): `ufmd identify` on it ends with a
#: segmentation fault. Hence no byte-mutated .mat in the fuzz test below, which runs in-process.
MAT_SEGFAULT = b"MATLAB 5.0 MAT-file".ljust(124, b" ") + b"\x00\x01IM" + bytes.fromhex(
    "0e00000048000000060000000800000006080000000000000500000008000000010000000100000001000100790000080000000000000000")


@pytest.mark.xfail(reason="scipy.io.loadmat (1.17.1) dies of SIGSEGV on it: its v5 reader is not hardened "
                   "against damaged files (docs/identification.md)", strict=False)
def test_a_damaged_mat_file_is_a_data_error_not_a_crashed_process(data_dir):
    path = data_dir / "segfault.mat"
    path.write_bytes(MAT_SEGFAULT)
    script = f"from ufmd.ident import data\ntry:\n    data.load({str(path)!r})\nexcept data.DataError:\n    pass"
    finished = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert finished.returncode == 0, finished.stderr.decode()[-500:]


@pytest.mark.parametrize("kind", sorted(READER_CRASHES_FOUND, key=str), ids=lambda kind: f"{kind[0].__name__}{kind[1]}")
def test_the_reader_crashes_fuzzing_found_are_data_errors(data_dir, kind):
    path = data_dir / f"known{kind[1]}"
    path.write_bytes(READER_CRASHES_FOUND[kind])
    with pytest.raises(ident_data.DataError):
        ident_data.load(path)


@fuzz(0.5)
@given(data_files(), st.builds(ident_data.Selection, st.none() | columns, st.none() | columns,
                               st.none() | st.sampled_from(["data", "m", "u"]), st.none() | columns),
       st.none() | st.floats(), seeds)
def test_data_files_load_or_raise_data_error(data_dir, file, selection, ts_s, seed):
    suffix, content = file
    path = data_dir / f"record{suffix}"
    mutants = 0 if suffix == ".mat" else MUTANTS
    for each in inputs("identification data files (CSV, text, .mat, .npz)", content, seed, mutants):
        path.write_bytes(each)
        with python_recursion_limit():
            _check_record(path, selection, ts_s)


def _check_record(path: Path, selection: ident_data.Selection, ts_s: float | None) -> None:
    try:
        record = ident_data.load(path, selection, ts_s)
    except ident_data.DataError as exc:
        assert str(exc).startswith(str(path)) or str(exc).startswith("--ts")
        return
    assert len(record.u) == len(record.y) and record.ts_s > 0
    assert np.all(np.isfinite(record.u)) and np.all(np.isfinite(record.y))
