"""The supervisor's checks of each sample, as one pure step function for the daemon and the tuner.

The daemon's Supervisor (ufmd.safety) calls `check_sample` on Python floats once a cycle; the
tuner's closed loop (ufmd.tune.closed_loop) compiles this very function with numba and runs it on
every sample of every candidate, so that gains the tuner accepts are gains the supervisor lets
run, and a check added here is a check both have. Hence plain arithmetic on floats, ints and
bools, no calls between the functions here (numba compiles each function object alone), and a
fault is a code: `describe_fault` puts it in words, on the daemon's side only.

The checks, in order: the angle and the acceleration are finite; the device reports no encoder
fault; the accelerometer is inside its range; the angle is inside its limits; the angle did not
jump (move faster than `max_hub_speed_rad_s` over the time between the samples' own timestamps,
plus two encoder counts of slack); the encoder is not stuck (unchanged while driven hard); the
sample's time advances. Standard library only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

MissPolicy = Literal["hold", "safe"]


@dataclass(frozen=True)
class SafetyConfig:
    hub_angle_min_rad: float = -1.5
    hub_angle_max_rad: float = 1.5
    reference_margin_rad: float = 0.2  # a requested reference must stay this far inside the limits
    max_hub_speed_rad_s: float = 20.0  # faster than this between two samples, by their own times, is a jump
    stale_cycles: int = 3  # the sample time has not advanced for this many cycles
    # Encoder unchanged this long while driving hard (a time, not cycles: the arm runs blind
    # meanwhile, and 100 cycles at 100 Hz let it run past twice its limits) ...
    stuck_s: float = 0.1
    stuck_min_volts: float = 1.0  # ... with at least this output
    max_consecutive_overruns: int = 5
    max_late_s: float = 0.2  # a wake this late while running: the arm went without control that long
    miss_policy: MissPolicy = "hold"  # a cycle without a sample: write the last output again, or go safe
    # The longest run of cycles without a usable sample that is held, not a fault: as long as
    # the budget for a host that stalls (max_late_s), so that the output is held no longer
    # either way, whatever the period (0.2 s: 20 cycles at 100 Hz, 200 at 1 kHz).
    max_miss_gap_s: float = 0.2
    miss_window_s: float = 1.0  # ... and the share of such cycles in each window of this length
    max_miss_fraction: float = 0.25

    def __post_init__(self) -> None:
        if not self.hub_angle_min_rad < self.hub_angle_max_rad:
            raise ValueError("hub_angle_min_rad must be below hub_angle_max_rad")
        if not 0 <= self.reference_margin_rad < 0.5 * (self.hub_angle_max_rad - self.hub_angle_min_rad):
            raise ValueError(f"reference_margin_rad = {self.reference_margin_rad!r}: expected >= 0 and below half the angle range")
        for name in ("max_hub_speed_rad_s", "stuck_s", "stuck_min_volts", "max_late_s", "max_miss_gap_s", "miss_window_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected > 0")
        for name in ("stale_cycles", "max_consecutive_overruns"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected >= 1")
        if not 0 <= self.max_miss_fraction < 1:
            raise ValueError(f"max_miss_fraction = {self.max_miss_fraction!r}: expected 0 <= fraction < 1")
        if self.miss_policy not in ("hold", "safe"):
            raise ValueError(f"miss_policy = {self.miss_policy!r}: expected 'hold' or 'safe'")


FAULT_NONE = 0
FAULT_ANGLE_NOT_FINITE = 1
FAULT_ACCEL_NOT_FINITE = 2
FAULT_ENCODER = 3
FAULT_ACCEL_SATURATED = 4
FAULT_ANGLE_LIMIT = 5
FAULT_JUMP = 6
FAULT_STUCK = 7
FAULT_STALE = 8


class SampleLimits(NamedTuple):
    """The checks' constants, derived once from a SafetyConfig and the device."""

    angle_min_rad: float
    angle_max_rad: float
    accel_min_mps2: float  # the accelerometer's range: a reading at either end is saturated
    accel_max_mps2: float
    max_hub_speed_rad_s: float
    jump_slack_rad: float  # two encoder counts: quantisation never reads as a jump
    stuck_cycles: int  # `stuck_s` at the loop's period
    stuck_min_volts: float
    stale_cycles: int


def sample_limits(
    config: SafetyConfig, encoder_resolution_rad: float, accel_range_mps2: tuple[float, float], period_s: float
) -> SampleLimits:
    """The limits for samples `period_s` apart."""
    accel_min, accel_max = accel_range_mps2
    return SampleLimits(
        angle_min_rad=config.hub_angle_min_rad,
        angle_max_rad=config.hub_angle_max_rad,
        accel_min_mps2=accel_min,
        accel_max_mps2=accel_max,
        max_hub_speed_rad_s=config.max_hub_speed_rad_s,
        jump_slack_rad=2.0 * encoder_resolution_rad,
        stuck_cycles=max(1, round(config.stuck_s / period_s)),
        stuck_min_volts=config.stuck_min_volts,
        stale_cycles=config.stale_cycles,
    )


def check_sample(
    limits: SampleLimits, last_angle_rad: float, last_t_s: float, unchanged_cycles: int, stale_cycles: int,
    t_s: float, angle_rad: float, accel_mps2: float, encoder_fault: bool, accel_saturated: bool,
    last_output_volts: float,
) -> tuple[int, float, float, int, int]:
    """The first failed check of a sample (FAULT_NONE if none) and the history after it:
    (fault, last_angle_rad, last_t_s, unchanged_cycles, stale_cycles).

    The history starts as (NaN, NaN, 0, 0): the last angle (NaN: no sample yet), the time of the
    last sample whose time advanced, the samples in a row with the angle unchanged while driven
    hard, and those whose time did not advance. `encoder_fault` and `accel_saturated` are the
    device's own flags; `last_output_volts` is the output written after the previous sample. A
    sample that fails a check before the jump check leaves the history as it was.
    """
    if not math.isfinite(angle_rad):
        return FAULT_ANGLE_NOT_FINITE, last_angle_rad, last_t_s, unchanged_cycles, stale_cycles
    if not math.isfinite(accel_mps2):
        return FAULT_ACCEL_NOT_FINITE, last_angle_rad, last_t_s, unchanged_cycles, stale_cycles
    if encoder_fault:
        return FAULT_ENCODER, last_angle_rad, last_t_s, unchanged_cycles, stale_cycles
    if accel_saturated or not limits.accel_min_mps2 < accel_mps2 < limits.accel_max_mps2:
        return FAULT_ACCEL_SATURATED, last_angle_rad, last_t_s, unchanged_cycles, stale_cycles
    if not limits.angle_min_rad <= angle_rad <= limits.angle_max_rad:
        return FAULT_ANGLE_LIMIT, last_angle_rad, last_t_s, unchanged_cycles, stale_cycles
    if last_angle_rad == last_angle_rad:  # not NaN: there is a previous sample
        elapsed_s = max(t_s - last_t_s, 0.0)
        if abs(angle_rad - last_angle_rad) > limits.max_hub_speed_rad_s * elapsed_s + limits.jump_slack_rad:
            return FAULT_JUMP, angle_rad, last_t_s, unchanged_cycles, stale_cycles
        if angle_rad == last_angle_rad and abs(last_output_volts) >= limits.stuck_min_volts:
            unchanged_cycles += 1
            if unchanged_cycles >= limits.stuck_cycles:
                return FAULT_STUCK, angle_rad, last_t_s, unchanged_cycles, stale_cycles
        else:
            unchanged_cycles = 0
    if t_s <= last_t_s:
        stale_cycles += 1
        fault = FAULT_STALE if stale_cycles >= limits.stale_cycles else FAULT_NONE
        return fault, angle_rad, last_t_s, unchanged_cycles, stale_cycles
    return FAULT_NONE, angle_rad, t_s, unchanged_cycles, 0


def describe_fault(
    fault: int, limits: SampleLimits, last_angle_rad: float, last_t_s: float, unchanged_cycles: int,
    stale_cycles: int, t_s: float, angle_rad: float, accel_mps2: float,
) -> str:
    """The words for `fault`, which `check_sample` found in the sample (t_s, angle, accel) after
    `last_angle_rad` and `last_t_s`, and counted `unchanged_cycles` and `stale_cycles` (as it
    returned them)."""
    if fault == FAULT_ANGLE_NOT_FINITE:
        return f"hub angle not finite ({angle_rad!r})"
    if fault == FAULT_ACCEL_NOT_FINITE:
        return f"tip acceleration not finite ({accel_mps2!r})"
    if fault == FAULT_ENCODER:
        return "the device reports an encoder fault"
    if fault == FAULT_ACCEL_SATURATED:
        return f"accelerometer saturated ({accel_mps2:.3g} m/s^2)"
    if fault == FAULT_ANGLE_LIMIT:
        return f"hub angle {angle_rad:.4f} rad outside [{limits.angle_min_rad}, {limits.angle_max_rad}] rad"
    if fault == FAULT_JUMP and not t_s > last_t_s:  # no time passed: a sample clock that stands, not the hub
        return (
            f"sample stale: time {t_s} s not advancing while the hub angle moved "
            f"{angle_rad - last_angle_rad:+.4f} rad (beyond {limits.jump_slack_rad:.2g} rad of encoder slack)"
        )
    if fault == FAULT_JUMP:
        return (
            f"hub angle jumped {angle_rad - last_angle_rad:+.4f} rad in "
            f"{(t_s - last_t_s) * 1e3:.3g} ms (faster than {limits.max_hub_speed_rad_s:g} rad/s, "
            f"beyond {limits.jump_slack_rad:.2g} rad of encoder slack)"
        )
    if fault == FAULT_STUCK:
        return (
            f"encoder stuck: hub angle unchanged for {unchanged_cycles} cycles "
            f"at >= {limits.stuck_min_volts} V"
        )
    if fault == FAULT_STALE:
        return f"sample stale: time {t_s} s not advancing for {stale_cycles} cycles"
    raise ValueError(f"fault code {fault!r}: not a fault of check_sample")
