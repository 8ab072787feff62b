"""The serial protocol's building blocks: the CRC variant, COBS, and the frame decoder's
promise that no input makes it raise anything but FrameError or yield a frame with a bad CRC."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ufmd.protocol import cobs
from ufmd.protocol.crc16 import CHECK, crc16
from ufmd.protocol.facts import DeviceFacts
from ufmd.protocol.messages import Command, Hello, HelloReply, ReadRequest, SampleReply, Safe
from ufmd.protocol.serial_frames import (
    MAX_ENCODED_BYTES,
    FrameError,
    FrameSplitter,
    decode,
    encode,
)

FACTS = DeviceFacts(8192, 16, 12, -10000, 10000, 2048, 50000)
MESSAGES = [
    Hello(1, 100),
    HelloReply(1, 100, FACTS, 65530, 123456789),
    ReadRequest(7),
    SampleReply(7, 6, 0x03, 0xFFFF_FFFF, -32768, 4_000_000_000),
    Command(255, 4095),
    Safe(0),
]


def _crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE straight from its definition, one bit at a time."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_is_ccitt_false_by_its_check_value():
    assert CHECK == 0x29B1
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF  # init, no xorout


@given(st.binary(max_size=64))
def test_crc_table_matches_the_bitwise_definition_and_leaves_a_zero_residue(data):
    crc = crc16(data)
    assert crc == _crc_bitwise(data)
    assert crc16(data + crc.to_bytes(2, "big")) == 0


@pytest.mark.parametrize(
    "raw, encoded",
    [  # the examples of the COBS article (Cheshire and Baker), as Wikipedia lists them
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
        (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    ],
)
def test_cobs_reference_vectors(raw, encoded):
    assert cobs.encode(raw) == encoded
    assert cobs.decode(encoded) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trips_without_zero_bytes(data):
    encoded = cobs.encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + 1 + len(data) // 254
    assert cobs.decode(encoded) == data


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips_in_one_delimited_frame(message):
    wire = encode(message)
    assert wire.endswith(b"\x00") and wire.count(0) == 1
    assert len(wire) - 1 <= MAX_ENCODED_BYTES
    assert decode(wire[:-1]) == message


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_single_bit_error_is_detected(message):
    """CRC-16 detects every single-bit error in the payload and CRC; a flipped COBS code byte
    changes the frame's structure, which the length or CRC check catches too."""
    encoded = encode(message)[:-1]
    for i in range(len(encoded)):
        for bit in range(8):
            damaged = bytearray(encoded)
            damaged[i] ^= 1 << bit
            if 0 in damaged:
                continue  # the splitter would cut the frame in two here
            with pytest.raises(FrameError):
                decode(bytes(damaged))


def test_frame_errors_say_what_is_wrong():
    good = encode(ReadRequest(3))[:-1]
    with pytest.raises(FrameError, match="CRC mismatch"):
        decode(good[:-1] + bytes([good[-1] ^ 0x10]))
    with pytest.raises(FrameError, match="runs past"):
        decode(b"\x09\x01")
    with pytest.raises(FrameError, match="too short"):
        decode(cobs.encode(b"\x02\x03"))
    with pytest.raises(FrameError, match="unknown frame type 0x7E"):
        decode(cobs.encode(b"\x7e" + crc16(b"\x7e").to_bytes(2, "big")))
    short = b"\x82\x01"
    with pytest.raises(FrameError, match="SAMPLE frame of 2 bytes, expected 14"):
        decode(cobs.encode(short + crc16(short).to_bytes(2, "big")))
    splitter = FrameSplitter()
    splitter.feed(b"\x05" * (MAX_ENCODED_BYTES + 1))
    with pytest.raises(FrameError, match="no delimiter"):
        splitter.next_frame()
    splitter.feed(b"\x05\x05\x00" + encode(ReadRequest(4)))
    assert decode(splitter.next_frame()) == ReadRequest(4)  # the rest of the long frame is dropped


WORKED_EXAMPLES = {  # docs/serial-protocol.md, "Worked examples"
    Hello(1, 100): "04 01 01 64 03 02 AA 00",
    ReadRequest(1): "05 02 01 6B 4C 00",
    Command(1, 2458): "07 03 01 9A 09 4E 25 00",
    Safe(2): "05 04 02 F1 89 00",
    SampleReply(1, 1, 0, 65530, -655, 2_010_000): "04 82 01 01 03 FA FF 01 06 71 FD 90 AB 1E 03 D8 17 00",
}


@pytest.mark.parametrize("message", WORKED_EXAMPLES, ids=lambda m: type(m).__name__)
def test_the_protocol_documents_worked_examples_are_what_the_encoder_sends(message):
    doc = (Path(__file__).resolve().parents[1] / "docs" / "serial-protocol.md").read_text()
    wire = WORKED_EXAMPLES[message]
    assert encode(message).hex(" ").upper() == wire
    assert f"wire {wire}" in doc
