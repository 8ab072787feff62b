"""What a DAQ device says about itself in its handshake, and the status bits it reports.

Both wire protocols (serial and CAN) carry these same facts and bits, so the drivers, the
emulated devices and the docs share one definition.
"""

from __future__ import annotations

from dataclasses import dataclass

#: The protocol version this code speaks (both links); a device that reports another is refused.
PROTOCOL_VERSION = 1

#: What the wire types can carry: `dac_code` is a u16, the DAC's range travels as i16 mV, and
#: `watchdog_ms` is a u16.
DAC_BITS_MAX = 16
DAC_MV_MIN = -32768
DAC_MV_MAX = 32767
WATCHDOG_MS_MAX = 65535

#: The accelerometer reading is a signed 16-bit ADC code; full scale is ±ACCEL_CODE_SPAN codes.
ACCEL_CODE_SPAN = 32768
ACCEL_CODE_MIN = -32768
ACCEL_CODE_MAX = 32767

# Device status bits (one byte in every sample).
DEV_OUTPUT_SAFE = 1 << 0  # forced safe (power-up, HELLO, SAFE, watchdog, rejected COMMAND), not "at the safe code"
DEV_ACCEL_SATURATED = 1 << 1  # the accelerometer reading is at an end of its range
DEV_ENCODER_FAULT = 1 << 2  # the encoder interface saw an invalid transition or lost its signal
DEV_WATCHDOG_TRIPPED = 1 << 3  # the watchdog made the output safe; set until SAFE or HELLO clears the trip
DEV_RX_ERROR = 1 << 4  # a frame dropped (damaged, unknown, over-long) or a COMMAND rejected since the last sample
DEV_DAC_FAULT = 1 << 5  # the DAC did not accept the last command
DEV_NOT_CONFIGURED = 1 << 6  # no valid handshake since power-up: COMMAND and SAFE are ignored

STATUS_BIT_NAMES = {
    DEV_OUTPUT_SAFE: "output safe",
    DEV_ACCEL_SATURATED: "accelerometer saturated",
    DEV_ENCODER_FAULT: "encoder fault",
    DEV_WATCHDOG_TRIPPED: "watchdog tripped",
    DEV_RX_ERROR: "rejected a damaged frame",
    DEV_DAC_FAULT: "DAC fault",
    DEV_NOT_CONFIGURED: "not configured",
}


def dac_problems(dac_bits: int, dac_range_volts: tuple[float, float]) -> list[str]:
    """Why the protocols cannot carry a DAC of `dac_bits` over `dac_range_volts` (empty if they can)."""
    out = []
    if not 1 <= dac_bits <= DAC_BITS_MAX:
        out.append(f"dac_bits = {dac_bits}: the protocols carry 1..{DAC_BITS_MAX}-bit DAC codes")
    lo, hi = dac_range_volts
    if not (DAC_MV_MIN <= round(lo * 1000) and round(hi * 1000) <= DAC_MV_MAX):
        out.append(
            f"dac_range_volts = {dac_range_volts}: the protocols carry {DAC_MV_MIN / 1000:g} .. {DAC_MV_MAX / 1000:g} V"
        )
    return out


def status_text(status: int) -> str:
    """The names of the bits set in `status`, for messages and logs."""
    names = [name for bit, name in STATUS_BIT_NAMES.items() if status & bit]
    return ", ".join(names) if names else "ok"


@dataclass(frozen=True, slots=True)
class DeviceFacts:
    """The device's fixed properties, as reported in its handshake reply."""

    encoder_counts_per_rev: int  # quadrature counts per hub revolution
    encoder_bits: int  # width of the device's counter: counts wrap modulo 2**encoder_bits
    dac_bits: int  # code 0 .. 2**dac_bits - 1
    dac_min_mv: int  # the volts of code 0, in mV
    dac_max_mv: int  # the volts one step above the top code, in mV (a bipolar DAC's top is max - step)
    dac_safe_code: int  # the code the device drives on SAFE and on a watchdog trip
    accel_full_scale_mm_s2: int  # the accelerometer's ± range, in mm/s^2 (code ±32768)

    def problems(self) -> list[str]:
        """What makes these facts unusable (empty if none)."""
        out = []
        if self.encoder_counts_per_rev < 1:
            out.append(f"encoder_counts_per_rev = {self.encoder_counts_per_rev}: expected >= 1")
        if not 2 <= self.encoder_bits <= 32:
            out.append(f"encoder_bits = {self.encoder_bits}: expected 2..32")
        if not 1 <= self.dac_bits <= DAC_BITS_MAX:
            out.append(f"dac_bits = {self.dac_bits}: expected 1..{DAC_BITS_MAX}")
        if not self.dac_min_mv < self.dac_max_mv:
            out.append(f"DAC range [{self.dac_min_mv}, {self.dac_max_mv}] mV: expected min < max")
        if not 0 <= self.dac_safe_code < 2**self.dac_bits:
            out.append(f"dac_safe_code = {self.dac_safe_code}: outside the DAC's codes")
        if self.accel_full_scale_mm_s2 < 1:
            out.append(f"accel_full_scale_mm_s2 = {self.accel_full_scale_mm_s2}: expected >= 1")
        return out
