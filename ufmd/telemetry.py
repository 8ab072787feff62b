"""The telemetry ring: the last cycles of the loop, one row per cycle in a preallocated buffer,
written by the control thread alone and read by anyone, in this process or another.

The rows' layout comes from ufmd.telemetry_schema. The writer fills `row` (a ctypes structure,
so each field is a plain attribute store) during the cycle and `push` copies it into the ring
in one slice assignment: no per-field work, no allocation.

The ring can live in a shared memory buffer (a memfd the daemon hands to its bus process), so
that the process that publishes telemetry reads the samples without the control process doing
anything for it. There is one writer; a reader copies with `since` and learns from the sequence
numbers what it missed. The writer stores a cycle's row first and the sequence counter last;
on x86-64 (the rig PC) another process sees one thread's stores in that order, so a reader that
sees the counter sees the row behind it (a weakly ordered CPU would need a barrier here). The
reader reads the counter again after its copy and drops what the writer overwrote meanwhile.
"""

from __future__ import annotations

import ctypes
import math
import mmap
import os
from typing import Any

import numpy as np

from ufmd.telemetry_schema import FIELDS


class Row(ctypes.Structure):
    """One cycle's telemetry, the fields of ufmd.telemetry_schema laid out as C would: what the
    loop fills and the ring holds."""

    _fields_ = [(f.name, np.ctypeslib.as_ctypes_type(np.dtype(f.dtype))) for f in FIELDS]
    __slots__ = ()  # a misspelt field is an AttributeError, not a value stored where nobody reads


ROW_DTYPE = np.dtype(Row)
_HEADER_BYTES = 64  # the sequence counter, the capacity and the row size, padded to a cache line


def capacity_for(requested: int) -> int:
    """The ring's size: a power of two of at least `requested` (and 16) entries."""
    return 1 << max(4, math.ceil(math.log2(max(requested, 2))))


def buffer_bytes(capacity: int) -> int:
    return _HEADER_BYTES + ROW_DTYPE.itemsize * capacity


class TelemetryRing:
    """`seq` counts every cycle ever pushed; cycle i lives at index i & (capacity - 1)."""

    def __init__(self, capacity: int, buffer: Any = None, reader: bool = False) -> None:
        """`buffer`: shared memory to live in (a new ring's is zeroed); `reader`: another process
        writes it (the buffer may be read-only)."""
        size = capacity_for(capacity)
        self.capacity = size
        self._mask = size - 1
        self._buffer = buffer if buffer is not None else bytearray(buffer_bytes(size))
        header = np.ndarray((3,), dtype=np.int64, buffer=self._buffer, offset=0)
        self._header = header
        if reader:
            if (int(header[1]), int(header[2])) != (size, ROW_DTYPE.itemsize):
                raise ValueError(
                    f"the shared ring holds {int(header[1])} rows of {int(header[2])} bytes, not {size} of "
                    f"{ROW_DTYPE.itemsize}: its writer runs with another capacity or another telemetry schema"
                )
        else:
            header[1], header[2] = size, ROW_DTYPE.itemsize
        self.rows = np.ndarray((size,), dtype=ROW_DTYPE, buffer=self._buffer, offset=_HEADER_BYTES)
        self.row = Row()
        self._row_bytes = memoryview(self.row).cast("B")
        self._ring_bytes = memoryview(self._buffer).cast("B")
        self._seq = int(header[0])

    @property
    def seq(self) -> int:
        return int(self._header[0])

    def push(self) -> None:
        """Store `row` as the next cycle (the writer's call)."""
        seq = self._seq
        start = _HEADER_BYTES + (seq & self._mask) * ROW_DTYPE.itemsize
        self._ring_bytes[start:start + ROW_DTYPE.itemsize] = self._row_bytes
        self._seq = seq + 1
        self._header[0] = seq + 1

    def rows_since(self, first_seq: int) -> tuple[np.ndarray, np.ndarray]:
        """The sequence numbers and a copy of the rows from `first_seq` on still in the ring."""
        end = self.seq
        start = max(first_seq, end - self.capacity, 0)
        seqs = np.arange(start, end)
        rows = self.rows[seqs & self._mask]
        overwritten = self.seq - self.capacity  # entries at or below it may be written over now
        if overwritten >= start:
            keep = seqs > overwritten
            seqs, rows = seqs[keep], rows[keep]
        return seqs, rows

    def since(self, first_seq: int) -> dict[str, np.ndarray]:
        """`rows_since` as columns by field name, and "seq"."""
        seqs, rows = self.rows_since(first_seq)
        out = {f.name: rows[f.name] for f in FIELDS}
        out["seq"] = seqs
        return out


class SharedRing:
    """A TelemetryRing in a memfd: `fd` is what another process maps with `attach`.

    Every page is written once here: else the loop's first pass through the ring would fault
    each new page in (a page fault in the control thread every 50 or so cycles) and the
    process's resident memory would grow by the ring's size over that pass (11 minutes at
    100 Hz with the default capacity), which reads as a leak."""

    def __init__(self, capacity: int) -> None:
        size = capacity_for(capacity)
        self.fd = os.memfd_create("ufmd-telemetry", 0)
        os.ftruncate(self.fd, buffer_bytes(size))
        self._map = mmap.mmap(self.fd, buffer_bytes(size))
        self._map.write(bytes(buffer_bytes(size)))
        self.ring = TelemetryRing(size, memoryview(self._map))

    def close(self) -> None:
        os.close(self.fd)


def attach(fd: int, capacity: int) -> TelemetryRing:
    """The ring another process shares through `fd`, mapped read-only with its pages mapped
    at once (MAP_POPULATE), so that this process's resident memory does not grow either."""
    mapping = mmap.mmap(fd, buffer_bytes(capacity_for(capacity)), flags=mmap.MAP_SHARED | mmap.MAP_POPULATE,
                        prot=mmap.PROT_READ)
    return TelemetryRing(capacity, memoryview(mapping), reader=True)
