"""Unwrapping of a device's free-running counters (encoder counts, its µs clock).

A device sends the low `bits` bits of its counter; the host keeps the full value by assuming
that it moves by less than half the modulus between two readings. For a 16-bit encoder counter
at 8192 counts/rev that is 4 revolutions per sample, far beyond what the hub can do.
"""

from __future__ import annotations


class Unwrapper:
    """The full value of one counter of `bits` bits, from its successive readings."""

    __slots__ = ("_mask", "_half", "_modulus", "_last", "value")

    def __init__(self, bits: int) -> None:
        if not 2 <= bits <= 64:
            raise ValueError(f"counter width {bits} bits: expected 2..64")
        self._modulus = 1 << bits
        self._mask = self._modulus - 1
        self._half = 1 << (bits - 1)
        self._last = 0
        self.value = 0

    def reset(self, raw: int, value: int) -> None:
        """Start from a reading `raw` that stands for the full value `value`."""
        self._last = raw & self._mask
        self.value = value

    def update(self, raw: int) -> int:
        """The full value for the next reading."""
        delta = (raw - self._last) & self._mask
        if delta >= self._half:
            delta -= self._modulus
        self._last = raw & self._mask
        self.value += delta
        return self.value

    def signed(self, raw: int) -> int:
        """`raw` read as a two's-complement number of this counter's width."""
        raw &= self._mask
        return raw - self._modulus if raw >= self._half else raw
