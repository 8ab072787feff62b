"""The serial DAQ protocol's frames: layouts, CRC, COBS framing (docs/serial-protocol.md).

On the wire a frame is COBS(payload ‖ CRC) followed by one 0x00. The payload is a type byte
and a fixed-length little-endian body; the CRC is CRC-16/CCITT-FALSE over the payload, sent
high byte first, so the CRC over payload ‖ CRC is zero. `FrameError` is the only exception the
decoding side raises, whatever bytes it is given.
"""

from __future__ import annotations

import struct
from typing import Callable

from ufmd.protocol import cobs
from ufmd.protocol.crc16 import crc16
from ufmd.protocol.facts import DeviceFacts
from ufmd.protocol.messages import Command, Hello, HelloReply, Message, ReadRequest, SampleReply, Safe

DELIMITER = 0

# Frame types: host → device below 0x80, device → host from 0x80.
HELLO = 0x01
READ = 0x02
COMMAND = 0x03
SAFE = 0x04
HELLO_REPLY = 0x81
SAMPLE = 0x82

_LAYOUTS = {
    HELLO: struct.Struct("<BBH"),  # type, protocol_version, watchdog_ms
    READ: struct.Struct("<BB"),  # type, seq
    COMMAND: struct.Struct("<BBH"),  # type, seq, dac_code
    SAFE: struct.Struct("<BB"),  # type, seq
    # type, protocol_version, watchdog_ms, encoder_counts_per_rev, encoder_bits, dac_bits,
    # dac_min_mv, dac_max_mv, dac_safe_code, accel_full_scale_mm_s2, counts, t_us
    HELLO_REPLY: struct.Struct("<BBHIBBhhHIII"),
    # type, seq, command_seq, status, counts, accel_code, t_us
    SAMPLE: struct.Struct("<BBBBIhI"),
}
TYPE_NAMES = {
    HELLO: "HELLO", READ: "READ", COMMAND: "COMMAND", SAFE: "SAFE", HELLO_REPLY: "HELLO_REPLY", SAMPLE: "SAMPLE",
}

#: The longest encoded frame (without its delimiter): the largest payload, its CRC, COBS overhead.
MAX_ENCODED_BYTES = max(s.size for s in _LAYOUTS.values()) + 2 + 1


class FrameError(ValueError):
    """Bytes that are not a valid frame of this protocol; the message says what is wrong."""


# -- encoding ----------------------------------------------------------------------------------


def pack(message: Message) -> bytes:
    """The payload (type byte and body) of `message`, without CRC or framing."""
    try:
        return _PACKERS[type(message)](message)
    except struct.error as exc:
        raise FrameError(f"{type(message).__name__}: a field does not fit its wire type: {exc}") from None


def seal(payload: bytes) -> bytes:
    """`payload` with its CRC appended, high byte first."""
    return payload + crc16(payload).to_bytes(2, "big")


def frame(sealed: bytes) -> bytes:
    """A sealed payload as it goes on the wire: COBS-encoded, then the delimiter."""
    return cobs.encode(sealed) + b"\x00"


def encode(message: Message) -> bytes:
    """`message` as it goes on the wire: packed, sealed, framed."""
    return frame(seal(pack(message)))


def _pack_reply(m: HelloReply) -> bytes:
    f = m.facts
    return _LAYOUTS[HELLO_REPLY].pack(
        HELLO_REPLY, m.protocol_version, m.watchdog_ms, f.encoder_counts_per_rev, f.encoder_bits, f.dac_bits,
        f.dac_min_mv, f.dac_max_mv, f.dac_safe_code, f.accel_full_scale_mm_s2, m.counts, m.t_us,
    )


_PACKERS: dict[type, Callable[..., bytes]] = {
    Hello: lambda m: _LAYOUTS[HELLO].pack(HELLO, m.protocol_version, m.watchdog_ms),
    ReadRequest: lambda m: _LAYOUTS[READ].pack(READ, m.seq),
    Command: lambda m: _LAYOUTS[COMMAND].pack(COMMAND, m.seq, m.dac_code),
    Safe: lambda m: _LAYOUTS[SAFE].pack(SAFE, m.seq),
    HelloReply: _pack_reply,
    SampleReply: lambda m: _LAYOUTS[SAMPLE].pack(
        SAMPLE, m.seq, m.command_seq, m.status, m.counts, m.accel_code, m.t_us
    ),
}


# -- decoding ----------------------------------------------------------------------------------


def decode(encoded: bytes) -> Message:
    """The message in one frame as received (COBS-encoded, delimiter removed)."""
    return unpack(unseal(unframe(encoded)))


def unframe(encoded: bytes) -> bytes:
    """The sealed payload of a received frame (COBS-decoded)."""
    try:
        return cobs.decode(encoded)
    except cobs.CobsError as exc:
        raise FrameError(str(exc)) from None


def unseal(sealed: bytes) -> bytes:
    """The payload of a sealed frame whose CRC is right."""
    if len(sealed) < 3:
        raise FrameError(f"frame of {len(sealed)} bytes: too short for a type byte and a CRC")
    payload = sealed[:-2]
    received = int.from_bytes(sealed[-2:], "big")
    computed = crc16(payload)
    if received != computed:
        raise FrameError(f"CRC mismatch: frame says 0x{received:04X}, payload gives 0x{computed:04X}")
    return payload


def unpack(payload: bytes) -> Message:
    """The message in a payload whose CRC has been checked; FrameError for an unknown type or length."""
    if not payload:
        raise FrameError("empty payload: no type byte")
    kind = payload[0]
    layout = _LAYOUTS.get(kind)
    if layout is None:
        raise FrameError(f"unknown frame type 0x{kind:02X}")
    if len(payload) != layout.size:
        raise FrameError(f"{TYPE_NAMES[kind]} frame of {len(payload)} bytes, expected {layout.size}")
    fields = layout.unpack(payload)[1:]
    if kind == SAMPLE:
        return SampleReply(*fields)
    if kind == HELLO_REPLY:
        version, watchdog_ms, *facts, counts, t_us = fields
        return HelloReply(version, watchdog_ms, DeviceFacts(*facts), counts, t_us)
    return _HOST_MESSAGES[kind](*fields)


_HOST_MESSAGES: dict[int, Callable[..., Message]] = {HELLO: Hello, READ: ReadRequest, COMMAND: Command, SAFE: Safe}


class FrameSplitter:
    """Cuts a byte stream into frames at each delimiter; empty frames (a resync) are skipped."""

    def __init__(self, max_encoded_bytes: int = MAX_ENCODED_BYTES) -> None:
        self.max_encoded_bytes = max_encoded_bytes
        self._buffer = bytearray()
        self._skipping = False  # inside an overlong frame: drop up to the next delimiter

    def feed(self, data: bytes) -> None:
        """Append bytes as they arrive."""
        self._buffer += data

    def next_frame(self) -> bytes | None:
        """The next complete frame, or None until one has arrived. A frame longer than any this
        protocol sends is dropped with a FrameError, and the splitter resynchronises at the
        next delimiter."""
        buffer = self._buffer
        while True:
            end = buffer.find(DELIMITER)
            if end < 0:
                if len(buffer) > self.max_encoded_bytes:
                    dropped = len(buffer)
                    buffer.clear()
                    self._skipping = True
                    raise FrameError(f"no delimiter within {dropped} bytes: longer than any frame")
                return None
            encoded = bytes(buffer[:end])
            del buffer[: end + 1]
            if self._skipping:
                self._skipping = False
                continue
            if not encoded:
                continue
            if len(encoded) > self.max_encoded_bytes:
                raise FrameError(f"frame of {len(encoded)} bytes: longer than any frame ({self.max_encoded_bytes})")
            return encoded

    def clear(self) -> None:
        """Forget what has arrived (before a handshake)."""
        self._buffer.clear()
        self._skipping = False
