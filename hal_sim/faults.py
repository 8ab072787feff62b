"""Faults the simulated rig can be told to show, for tests and soak runs.

Each method switches one fault on; it stays until `clear()`. An encoder jump is a one-off
offset that persists, as lost counts do on a real encoder. `[[sim.faults]]` in the
configuration schedules them on the rig's own clock (seconds since the HAL was opened), so that
a daemon under test, even under systemd, meets a fault nobody has to inject by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

FaultKind = Literal[
    "encoder-jump", "encoder-stuck", "encoder-fault", "accel-nan", "accel-saturated", "sample-stale", "dac-failure",
    "read-timeout",
]
FAULT_KINDS: tuple[str, ...] = FaultKind.__args__  # type: ignore[attr-defined]


@dataclass(frozen=True)
class ScheduledFault:
    kind: FaultKind
    at_s: float  # on the rig's clock: seconds since open()
    duration_s: float = 0.0  # how long it lasts; 0: until the rig is opened again
    rad: float = 0.5  # the size of an encoder jump

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"kind = {self.kind!r}: expected one of {', '.join(FAULT_KINDS)}")
        if not (math.isfinite(self.at_s) and self.at_s >= 0 and self.duration_s >= 0):
            raise ValueError(f"at_s = {self.at_s!r}, duration_s = {self.duration_s!r}: expected >= 0")


class FaultInjector:
    __slots__ = ("encoder_stuck", "encoder_offset_rad", "encoder_fault", "accel", "sample_stale", "dac_fails", "read_times_out")

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self.encoder_stuck = False
        self.encoder_offset_rad = 0.0
        self.encoder_fault = False  # the encoder interface reports a fault (a lost signal)
        self.accel: str | None = None  # None, "nan" or "saturated"
        self.sample_stale = False  # the sample's time stands still (a device clock that stopped)
        self.dac_fails = False
        self.read_times_out = False

    def stuck_encoder(self) -> None:
        self.encoder_stuck = True

    def encoder_jump(self, rad: float) -> None:
        self.encoder_offset_rad += rad

    def encoder_signal_lost(self) -> None:
        self.encoder_fault = True

    def stale_samples(self) -> None:
        self.sample_stale = True

    def accel_non_finite(self) -> None:
        self.accel = "nan"

    def accel_saturated(self) -> None:
        self.accel = "saturated"

    def dac_write_failure(self) -> None:
        self.dac_fails = True

    def read_timeout(self) -> None:
        self.read_times_out = True

    def switch(self, fault: ScheduledFault, on: bool) -> None:
        """A scheduled fault begins (on) or ends; an encoder jump only begins (its counts are lost)."""
        kind = fault.kind
        if kind == "encoder-jump":
            if on:
                self.encoder_jump(fault.rad)
        elif kind == "encoder-stuck":
            self.encoder_stuck = on
        elif kind == "encoder-fault":
            self.encoder_fault = on
        elif kind == "sample-stale":
            self.sample_stale = on
        elif kind in ("accel-nan", "accel-saturated"):
            self.accel = ("nan" if kind == "accel-nan" else "saturated") if on else None
        elif kind == "dac-failure":
            self.dac_fails = on
        else:
            self.read_times_out = on
