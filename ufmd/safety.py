"""The supervisor: the daemon's states, the checks made on every sample, and the latched fault.

States (docs/architecture.md, "States and safety"): IDLE (output held safe) -> ARMED ->
RUNNING; any fault -> FAULT, latched until an explicit reset, which returns to IDLE; STOPPED is
final. Only RUNNING drives the motor.

`check` runs in the hot path once per cycle: the checks of ufmd.checks (the law the tuner
compiles too) on the sample and the history kept here, a handful of float comparisons, no
allocation on the good path. It returns the reason of the first failed check, or None.

Time is the samples' own: a rate check (the jump limit) allows the motion of the time that
really passed between two samples, so a late wake or a stalled host never reads as a jumping
encoder. A cycle without a usable sample (a timeout, a damaged frame) is a miss: counted, handled
by `miss_policy` for that cycle, and a fault only past its budget (so many in a row, or so large a
share of a window), the way fieldbus watchdogs count lost frames. A miss whose sample came after
all (the device answered, later than the read's deadline: a slow host or link, not a broken one)
is counted as late and taken off the window's share, which judges the link; every miss, late or
lost, counts in the row: the output is never held blind for longer than the gap. A device that
is gone, an encoder that really jumps or sticks, a sample out of range, latch at once.
"""

from __future__ import annotations

import math

from ufmd.checks import FAULT_NONE, SafetyConfig, check_sample, describe_fault, sample_limits
from ufmd.hal import STATUS_ACCEL_SATURATED, STATUS_ENCODER_FAULT, HalInfo, Sample
from ufmd.states import State


class TransitionError(RuntimeError):
    """A command that the current state does not allow."""


def reference_violation(extent_rad: tuple[float, float], name: str, config: SafetyConfig) -> str | None:
    """Why a reference that spans `extent_rad` may not be run (None if it may): it must stay
    `reference_margin_rad` inside the hub angle limits, room for the overshoot of tracking it."""
    lo = config.hub_angle_min_rad + config.reference_margin_rad
    hi = config.hub_angle_max_rad - config.reference_margin_rad
    low, high = extent_rad
    if not (math.isfinite(low) and math.isfinite(high)):
        return f"reference {name} is not finite"
    if low < lo or high > hi:
        return (
            f"reference {name} spans [{low:.4g}, {high:.4g}] rad, outside [{lo:.4g}, {hi:.4g}] rad "
            f"(the hub angle limits [{config.hub_angle_min_rad:g}, {config.hub_angle_max_rad:g}] rad "
            f"less a margin of {config.reference_margin_rad:g} rad)"
        )
    return None


def output_violation(extent_volts: tuple[float, float], name: str, limits_volts: tuple[float, float]) -> str | None:
    """Why an excitation that spans `extent_volts` may not be played (None if it may): it must
    stay inside the output limits ([pid] output_min_volts .. output_max_volts, which the daemon
    keeps inside the DAC's range), the range every output of the loop is held to."""
    lo, hi = limits_volts
    low, high = extent_volts
    if not (math.isfinite(low) and math.isfinite(high)):
        return f"experiment {name} is not finite"
    if low < lo or high > hi:
        return (f"experiment {name} spans [{low:.4g}, {high:.4g}] V, outside the output limits [{lo:g}, {hi:g}] V "
                "([pid] output_min_volts, output_max_volts, inside the DAC's range)")
    return None


class Supervisor:
    def __init__(self, config: SafetyConfig, info: HalInfo, period_s: float) -> None:
        self.config = config
        self.state = State.IDLE
        self.fault_reason = ""
        self.fault_count = 0
        self.misses = 0  # cycles without a usable sample, over the whole run
        self.late_samples = 0  # of those, the ones whose sample came after all, too late
        self.late_wakes = 0  # wakes a period or more late, over the whole run
        self._limits = sample_limits(config, info.encoder_resolution_rad, info.accel_range_mps2, period_s)
        self._gap_cycles = max(1, round(config.max_miss_gap_s / period_s))  # misses in a row that fault
        self._window_cycles = max(1, round(config.miss_window_s / period_s))
        self._window_budget = int(config.max_miss_fraction * self._window_cycles)
        self._forget_history()

    def _forget_history(self) -> None:
        self._last_angle = math.nan
        self._last_t = math.nan
        self._stale = 0
        self._unchanged = 0
        self._consecutive_misses = 0
        self._window_seen = 0
        self._window_misses = 0

    # -- per-cycle checks: exactly one of `check` and `missed` per cycle --------------------

    def check(self, sample: Sample, last_output_volts: float) -> str | None:
        """The reason the sample shows a fault, or None."""
        self._count_cycle(missed=False)
        last_angle, last_t = self._last_angle, self._last_t
        fault, self._last_angle, self._last_t, self._unchanged, self._stale = check_sample(
            self._limits, last_angle, last_t, self._unchanged, self._stale,
            sample.t_s, sample.hub_angle_rad, sample.tip_accel_mps2,
            sample.status & STATUS_ENCODER_FAULT != 0, sample.status & STATUS_ACCEL_SATURATED != 0,
            last_output_volts,
        )
        if fault == FAULT_NONE:
            return None
        return describe_fault(
            fault, self._limits, last_angle, last_t, self._unchanged, self._stale,
            sample.t_s, sample.hub_angle_rad, sample.tip_accel_mps2,
        )

    def missed(self, why: str) -> str | None:
        """Count a cycle without a usable sample (`why`: the HAL's error); the reason once the
        misses exceed their budget, else None."""
        self.misses += 1
        self._consecutive_misses += 1
        self._count_cycle(missed=True)
        if self._consecutive_misses >= self._gap_cycles:
            return (f"{self._consecutive_misses} cycles in a row without a sample (budget "
                    f"{self.config.max_miss_gap_s:g} s: {self._gap_cycles} cycles); last: {why}")
        if self._window_misses > self._window_budget:
            return (
                f"{self._window_misses} of the last {self._window_seen} cycles without a sample (budget "
                f"{self.config.max_miss_fraction:.0%} of {self.config.miss_window_s:g} s); last: {why}"
            )
        return None

    def answered_late(self, samples: int) -> None:
        """Count `samples` misses of the last cycles whose samples came after all, too late (the
        device is alive, the host or its link was slow): they no longer count against the window's
        share of lost samples. Called before the cycle's own `check` or `missed`."""
        self.late_samples += samples
        self._window_misses = max(0, self._window_misses - samples)

    def _count_cycle(self, missed: bool) -> None:
        if self._window_seen >= self._window_cycles:
            self._window_seen = self._window_misses = 0
        self._window_seen += 1
        if missed:
            self._window_misses += 1
        else:
            self._consecutive_misses = 0

    def late(self, late_s: float) -> str | None:
        """Count a wake a period or more late; the reason when it left the arm without control
        (while running) for longer than the budget, else None."""
        self.late_wakes += 1
        if self.state is State.RUNNING and late_s > self.config.max_late_s:
            return f"the loop woke {late_s * 1e3:.0f} ms late: no control for longer than {self.config.max_late_s * 1e3:g} ms"
        return None

    def check_overruns(self, consecutive_overruns: int) -> str | None:
        if consecutive_overruns >= self.config.max_consecutive_overruns:
            return f"{consecutive_overruns} consecutive overruns (budget {self.config.max_consecutive_overruns})"
        return None

    # -- transitions ------------------------------------------------------------------------

    def latch(self, reason: str) -> None:
        if self.state is not State.FAULT:
            self.fault_count += 1
            self.fault_reason = reason
        self.state = State.FAULT

    def _require(self, command: str, *allowed: State) -> None:
        if self.state not in allowed:
            detail = f" ({self.fault_reason})" if self.state is State.FAULT else ""
            raise TransitionError(f"{command}: not allowed in state {self.state.name}{detail}")

    def arm(self) -> None:
        self._require("arm", State.IDLE)
        self.state = State.ARMED

    def start(self) -> None:
        self._require("start", State.ARMED)
        self.state = State.RUNNING

    def disarm(self) -> None:
        self._require("disarm", State.ARMED, State.RUNNING)
        self.state = State.IDLE

    def stop(self) -> None:
        self.state = State.STOPPED

    def reset(self) -> None:
        self._require("reset", State.FAULT)
        self.fault_reason = ""
        self._forget_history()
        self.state = State.IDLE
