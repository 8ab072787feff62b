"""Device codes ↔ SI units, from the facts a device reports in its handshake.

The arithmetic is the simulated rig's (hal_sim.simhal), so that a driver talking to an emulated
device sees exactly the rig the simulator shows: the DAC's code is round((v - v_min) / step)
clipped to the top code, with step = (v_max - v_min) / 2**bits, and the hub angle is
counts / (counts_per_rev / 2π).
"""

from __future__ import annotations

import math

from ufmd.protocol.facts import ACCEL_CODE_MAX, ACCEL_CODE_MIN, ACCEL_CODE_SPAN, DeviceFacts


class Scaling:
    """The conversions of one device, from its facts."""

    __slots__ = (
        "counts_per_rad", "mps2_per_code", "dac_min_volts", "dac_max_volts", "dac_step_volts",
        "dac_max_code", "accel_range_mps2",
    )

    def __init__(self, facts: DeviceFacts) -> None:
        self.counts_per_rad = facts.encoder_counts_per_rev / (2.0 * math.pi)
        self.accel_range_mps2 = facts.accel_full_scale_mm_s2 / 1000.0
        self.mps2_per_code = self.accel_range_mps2 / ACCEL_CODE_SPAN
        self.dac_min_volts = facts.dac_min_mv / 1000.0
        self.dac_max_volts = facts.dac_max_mv / 1000.0
        self.dac_step_volts = (self.dac_max_volts - self.dac_min_volts) / 2**facts.dac_bits
        self.dac_max_code = 2**facts.dac_bits - 1

    def angle_rad(self, counts: int) -> float:
        """The hub angle of an (unwrapped) count."""
        return counts / self.counts_per_rad

    def counts(self, angle_rad: float) -> int:
        """The encoder's count at `angle_rad` (the device's side)."""
        return round(angle_rad * self.counts_per_rad)

    def accel_mps2(self, code: int) -> float:
        """The acceleration of an ADC code."""
        return code * self.mps2_per_code

    def accel_code(self, mps2: float) -> int:
        """The ADC's code for `mps2`, clipped to its range (the device's side)."""
        return max(ACCEL_CODE_MIN, min(ACCEL_CODE_MAX, round(mps2 / self.mps2_per_code)))

    def dac_code(self, volts: float) -> int:
        """The DAC code for `volts`, which the caller has checked to lie within the DAC's range."""
        return min(round((volts - self.dac_min_volts) / self.dac_step_volts), self.dac_max_code)

    def dac_volts(self, code: int) -> float:
        """The volts the DAC puts out for `code`."""
        return self.dac_min_volts + code * self.dac_step_volts
