"""The telemetry ring: the last cycles of the loop, in preallocated columns, written by the
control thread alone and read by anyone, in this process or another.

The ring can live in a shared memory buffer (a memfd the daemon hands to its bus process), so
that the process that publishes telemetry reads the samples without the control process doing
anything for it. There is one writer; a reader copies with `since` and learns from the sequence
numbers what it missed. The writer stores a cycle's fields first and the sequence counter last;
on x86-64 (the rig PC) another process sees one thread's stores in that order, so a reader that
sees the counter sees the fields behind it (a weakly ordered CPU would need a barrier here). The
reader reads the counter again after its copy and drops what the writer overwrote meanwhile.
"""

from __future__ import annotations

import math
import mmap
import os
from typing import Any

import numpy as np

#: The columns, their types and units (the order is the buffer's layout).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("t_s", "f8"),  # the cycle's grid time since the loop started
    ("r_rad", "f8"),  # the reference (NaN when not running)
    ("y_rad", "f8"),  # the hub angle read (NaN when no sample came)
    ("u_volts", "f8"),  # the output written (the safe value when not running)
    ("accel_mps2", "f8"),  # the tip acceleration read
    ("state", "i1"),  # ufmd.safety.State
    ("missed", "i1"),  # 1: this cycle had no usable sample (counted against the miss budget)
    ("gains_revision", "i4"),  # which accepted gain set was active
)
_HEADER_BYTES = 64  # the sequence counter and the capacity, padded to a cache line


def capacity_for(requested: int) -> int:
    """The ring's size: a power of two of at least `requested` (and 16) entries."""
    return 1 << max(4, math.ceil(math.log2(max(requested, 2))))


def buffer_bytes(capacity: int) -> int:
    return _HEADER_BYTES + sum(np.dtype(t).itemsize * capacity for _, t in COLUMNS)


class TelemetryRing:
    """`seq` counts every cycle ever pushed; cycle i lives at index i & (capacity - 1)."""

    def __init__(self, capacity: int, buffer: Any = None, reader: bool = False) -> None:
        """`buffer`: shared memory to live in (a new ring's is zeroed); `reader`: another process
        writes it (the buffer may be read-only)."""
        size = capacity_for(capacity)
        self.capacity = size
        self._mask = size - 1
        self._buffer = buffer if buffer is not None else bytearray(buffer_bytes(size))
        header = np.ndarray((2,), dtype=np.int64, buffer=self._buffer, offset=0)
        self._header = header
        if reader:
            if int(header[1]) != size:
                raise ValueError(f"the shared ring holds {int(header[1])} entries, not {size}")
        else:
            header[1] = size
        offset = _HEADER_BYTES
        self.columns: dict[str, np.ndarray] = {}
        for name, dtype in COLUMNS:
            column = np.ndarray((size,), dtype=dtype, buffer=self._buffer, offset=offset)
            self.columns[name] = column
            setattr(self, name, column)
            offset += column.nbytes

    @property
    def seq(self) -> int:
        return int(self._header[0])

    def push(
        self, t_s: float, r: float, y: float, u: float, accel: float, state: int, missed: int, gains_revision: int
    ) -> None:
        header = self._header
        seq = int(header[0])
        i = seq & self._mask
        self.t_s[i] = t_s
        self.r_rad[i] = r
        self.y_rad[i] = y
        self.u_volts[i] = u
        self.accel_mps2[i] = accel
        self.state[i] = state
        self.missed[i] = missed
        self.gains_revision[i] = gains_revision
        header[0] = seq + 1

    def since(self, first_seq: int) -> dict[str, np.ndarray]:
        """Copies of the cycles from `first_seq` on that are still in the ring."""
        end = self.seq
        start = max(first_seq, end - self.capacity, 0)
        idx = np.arange(start, end) & self._mask
        out = {name: column[idx] for name, column in self.columns.items()}
        out["seq"] = np.arange(start, end)
        overwritten = self.seq - self.capacity  # entries at or below it may be written over now
        if overwritten >= start:
            keep = out["seq"] > overwritten
            out = {k: v[keep] for k, v in out.items()}
        return out


class SharedRing:
    """A TelemetryRing in a memfd: `fd` is what another process maps with `attach`."""

    def __init__(self, capacity: int) -> None:
        size = capacity_for(capacity)
        self.fd = os.memfd_create("ufmd-telemetry", 0)
        os.ftruncate(self.fd, buffer_bytes(size))
        self._map = mmap.mmap(self.fd, buffer_bytes(size))
        self.ring = TelemetryRing(size, memoryview(self._map))

    def close(self) -> None:
        os.close(self.fd)


def attach(fd: int, capacity: int) -> TelemetryRing:
    """The ring another process shares through `fd`, mapped read-only."""
    mapping = mmap.mmap(fd, buffer_bytes(capacity_for(capacity)), prot=mmap.PROT_READ)
    return TelemetryRing(capacity, memoryview(mapping), reader=True)
