"""CRC-16/CCITT-FALSE, the serial protocol's frame check.

The exact variant (the reveng catalogue names it CRC-16/IBM-3740; it is also called
CRC-16/CCITT-FALSE): width 16, poly 0x1021, init 0xFFFF, refin false, refout false,
xorout 0x0000, check 0x29B1 (the CRC of the ASCII bytes "123456789"). "CRC-16/CCITT" alone
names several variants (KERMIT, XMODEM, ...), which is why the parameters are spelt out.

Table-driven, one table built at import: a frame is about 16 bytes, so this costs a few
microseconds per frame in CPython.
"""

from __future__ import annotations

POLY = 0x1021
INIT = 0xFFFF
CHECK = 0x29B1


def _table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _table()


def crc16(data: bytes | bytearray | memoryview, crc: int = INIT) -> int:
    """The CRC of `data`; pass a previous result as `crc` to continue over more bytes."""
    table = _TABLE
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ byte]
    return crc
