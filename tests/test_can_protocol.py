"""The CAN protocol: its frames round-trip, its decoder refuses all but its own layouts with
CanProtocolError only, and ufmd/protocol/ufm_daq.dbc decodes the same frames to the same values."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from ufmd.protocol.can_frames import (
    SYNC_ID,
    CanIds,
    CanProtocolError,
    FeedbackA,
    FeedbackB,
    HelloReplyAssembler,
    InfoPage,
    SampleAssembler,
    decode,
    encode,
    error_text,
)
from ufmd.protocol.facts import DEV_OUTPUT_SAFE, DEV_WATCHDOG_TRIPPED, DeviceFacts
from ufmd.protocol.messages import Command, Hello, HelloReply, ReadRequest, SampleReply, Safe
from ufmd.protocol.scaling import Scaling

DBC = Path(__file__).resolve().parents[1] / "ufmd" / "protocol" / "ufm_daq.dbc"
FACTS = DeviceFacts(8192, 16, 12, -10000, 10000, 2048, 50000)
NODE = CanIds(1)


def _reassemble(frames, ids=NODE):
    samples, replies = SampleAssembler(), HelloReplyAssembler()
    out = []
    for arbitration_id, data in frames:
        part = decode(arbitration_id, data, ids)
        if isinstance(part, (FeedbackA, FeedbackB)):
            part = samples.add(part)
        elif isinstance(part, InfoPage):
            part = replies.add(part)
        if part is not None:
            out.append(part)
    return out


@pytest.mark.parametrize(
    "message",
    [
        Hello(1, 100),
        ReadRequest(200),
        Command(17, 4095),
        Safe(18),
        SampleReply(200, 18, DEV_OUTPUT_SAFE, 0xFFFF_FFFF, -32768, 123),
        HelloReply(1, 100, FACTS, 65530, 4_000_000_000),
    ],
    ids=lambda m: type(m).__name__,
)
@pytest.mark.parametrize("node_id", [1, 127])
def test_messages_round_trip_through_their_frames(message, node_id):
    ids = CanIds(node_id)
    frames = encode(message, ids)
    assert all(len(data) <= 8 and arbitration_id < 0x800 for arbitration_id, data in frames)
    assert _reassemble(frames, ids) == [message]


def test_output_frames_win_arbitration_over_sync():
    for node_id in (1, 127):
        ids = CanIds(node_id)
        assert ids.safe < ids.command < SYNC_ID < ids.feedback_a < ids.feedback_b


def test_frames_of_other_nodes_are_not_ours():
    frames = encode(SampleReply(1, 1, 0, 5, 5, 5), CanIds(2))
    assert [decode(i, d, NODE) for i, d in frames] == [None, None]


def test_samples_pair_only_within_one_sync():
    assembler = SampleAssembler()
    a_old, _ = (decode(i, d, NODE) for i, d in encode(SampleReply(1, 0, 0, 10, 1, 100), NODE))
    a_new, b_new = (decode(i, d, NODE) for i, d in encode(SampleReply(2, 0, 0, 20, 2, 200), NODE))
    assert assembler.add(a_old) is None
    assert assembler.add(b_new) is None  # seq 2 does not pair with seq 1
    assert assembler.add(a_new) == SampleReply(2, 0, 0, 20, 2, 200)


def test_malformed_frames_say_what_is_wrong():
    with pytest.raises(CanProtocolError, match="FEEDBACK_B: 6 data bytes, expected 7"):
        decode(NODE.feedback_b, bytes(6), NODE)
    with pytest.raises(CanProtocolError, match="page 9"):
        decode(NODE.info, bytes([9]) + bytes(7), NODE)
    assert error_text(0x040) == "bus-off"
    assert error_text(0x088) == "protocol violation, bus error"


# -- the DBC file ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dbc():
    return cantools.database.load_file(DBC, strict=True)


def test_dbc_parses_and_names_every_frame_of_node_1(dbc):
    expected = {
        "SAFE": (NODE.safe, 1), "COMMAND": (NODE.command, 3), "SYNC": (SYNC_ID, 1),
        "FEEDBACK_A": (NODE.feedback_a, 7), "FEEDBACK_B": (NODE.feedback_b, 7),
        "INFO": (NODE.info, 8), "HELLO": (NODE.hello, 4),
    }
    assert {m.name: (m.frame_id, m.length) for m in dbc.messages} == expected


def test_dbc_decodes_the_drivers_frames_to_the_drivers_values(dbc):
    scaling = Scaling(FACTS)
    (command_id, command), = encode(Command(5, 3000), NODE)
    assert dbc.decode_message(command_id, command) == pytest.approx({"seq": 5, "dac_voltage": scaling.dac_volts(3000)})
    (a_id, a), (b_id, b) = encode(SampleReply(9, 5, DEV_OUTPUT_SAFE | DEV_WATCHDOG_TRIPPED, 70000, -1234, 42), NODE)
    decoded_a = dbc.decode_message(a_id, a)
    assert (decoded_a["seq"], decoded_a["command_seq"], decoded_a["counts"]) == (9, 5, 70000)
    assert (decoded_a["output_safe"], decoded_a["watchdog_tripped"], decoded_a["dac_fault"]) == (1, 1, 0)
    assert dbc.decode_message(b_id, b) == pytest.approx({"seq": 9, "tip_accel": scaling.accel_mps2(-1234), "t_us": 42})
    pages = [dbc.decode_message(i, d) for i, d in encode(HelloReply(1, 100, FACTS, 65530, 77), NODE)]
    merged = {k: v for page in pages for k, v in page.items() if k != "page"}
    assert merged == {
        "protocol_version": 1, "encoder_bits": 16, "dac_bits": 12, "watchdog_ms": 100, "dac_safe_code": 2048,
        "dac_min_mv": -10000, "dac_max_mv": 10000, "encoder_counts_per_rev": 8192,
        "accel_full_scale_mm_s2": 50000, "handshake_counts": 65530, "handshake_t_us": 77,
    }


def test_frames_a_can_tool_builds_from_the_dbc_reach_the_node(dbc):
    hello = dbc.get_message_by_name("HELLO").encode({"protocol_version": 1, "watchdog_ms": 250})
    assert decode(NODE.hello, hello, NODE) == Hello(1, 250)
    command = dbc.get_message_by_name("COMMAND").encode({"seq": 3, "dac_voltage": 2.5})
    assert decode(NODE.command, command, NODE) == Command(3, Scaling(FACTS).dac_code(2.5))


@pytest.mark.parametrize(
    "message, text",
    [
        (Hello(1, 100), "0x601  01 00 64 00"),
        (ReadRequest(1), "0x180  01"),
        (Command(1, 2458), "0x101  01 9A 09"),
        (Safe(2), "0x081  02"),
        (SampleReply(1, 1, 0, 65530, -655, 2_010_000), "0x201  01 01 00 FA FF 00 00"),
        (SampleReply(1, 1, 0, 65530, -655, 2_010_000), "0x281  01 71 FD 90 AB 1E 00"),
    ],
)
def test_the_protocol_documents_example_frames_are_what_the_encoder_sends(message, text):
    doc = (Path(__file__).resolve().parents[1] / "docs" / "can-protocol.md").read_text()
    frames = {f"0x{i:03X}  {d.hex(' ').upper()}" for i, d in encode(message, NODE)}
    assert text in frames and text in doc
