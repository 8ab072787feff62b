"""Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999): a payload without zero bytes,
so that a single 0x00 can end every frame and a receiver resynchronises at the next one.

Encoding adds one byte, and one more per 254 non-zero bytes in a row; the serial protocol's frames are
short, so each costs exactly one byte.
"""

from __future__ import annotations


class CobsError(ValueError):
    """Bytes that are not a valid COBS encoding; the message says where."""


def encode(data: bytes | bytearray) -> bytes:
    """`data` stuffed so that it holds no 0x00 (the delimiter is not appended)."""
    out = bytearray(b"\x00")  # the first code byte, filled in when its block ends
    code_at = 0
    code = 1
    last = len(data) - 1
    for i, byte in enumerate(data):
        if byte:
            out.append(byte)
            code += 1
        if not byte or code == 0xFF:
            out[code_at] = code
            code = 1
            if byte and i == last:  # a full block ends the data: no code byte follows
                return bytes(out)
            code_at = len(out)
            out.append(0)
    out[code_at] = code
    return bytes(out)


def decode(data: bytes | bytearray) -> bytes:
    """The payload that `data` (one frame, without its delimiter) encodes."""
    out = bytearray()
    i = 0
    length = len(data)
    while i < length:
        code = data[i]
        if code == 0:
            raise CobsError(f"COBS: zero byte at offset {i} inside a frame")
        end = i + code
        if end > length:
            raise CobsError(f"COBS: code byte {code} at offset {i} runs past the frame's end ({length} bytes)")
        block = data[i + 1 : end]
        if 0 in block:
            raise CobsError(f"COBS: zero byte at offset {i + 1 + block.index(0)} inside a frame")
        out += block
        i = end
        if code < 0xFF and i < length:
            out.append(0)
    return bytes(out)
