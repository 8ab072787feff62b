"""The PID law: one definition, run by the daemon on floats and by the tuner on arrays.

Parallel form with a first-order filter on the derivative, in discrete time with period h:

    e      = r - y
    x      = e (derivative on error) or -y (derivative on measurement: no kick on a step of r)
    d(k)   = alpha d(k-1) + (1 - alpha) (x(k) - x(k-1)) / h,   alpha = Tf / (Tf + h)
    v      = Kp e + I + Kd d                       (unsaturated output: the P, I and D terms)
    u      = clip(v, u_min, u_max)                 (saturated: v was outside [u_min, u_max])
    I(k+1) = I(k) + Ki h e + anti-windup term      (forward Euler: e(k) acts from the next sample)

I is kept in volts, not as the integral of e, so changing Ki never moves the output; changing Kp or
Kd moves I by the opposite of their jump (`bumpless_shift`), so a gain change is bumpless.

`pid_step` is the law, once: the daemon's `Pid` calls it on Python floats, and the offline
tuner (ufmd.tune) compiles the same function with numba to run it over a population of gain
sets; this module itself depends on nothing but the standard library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

AntiWindup = Literal["back-calculation", "clamp", "none"]
DerivativeOn = Literal["measurement", "error"]


class NonFiniteInput(ValueError):
    """r or y is NaN or infinite; the controller's state is left as it was."""


@dataclass(frozen=True)
class PidGains:
    kp: float
    ki: float
    kd: float

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} = {value!r}: expected a finite number")
            object.__setattr__(self, name, float(value))


@dataclass(frozen=True)
class GainBounds:
    """The gains this rig accepts (inclusive ranges); anything outside is refused, not clipped.

    The defaults are a box every gain set of which the simulated rig survives on the shipped
    configuration (the study's model, the bang-bang and square references at 100 Hz: no fault
    in 177,429 gain sets on a grid over the box; tests/test_gain_bounds.py checks it). The gains
    that keep the rig in its limits do not fill a box (a stiff Kp needs Kd against the flexible
    mode), so a box that holds only survivors is narrow; widen it for a rig whose identified
    model allows more, and mind the daemon's prediction in each gains reply.
    """

    kp: tuple[float, float] = (2.0, 7.0)
    ki: tuple[float, float] = (0.0, 20.0)
    kd: tuple[float, float] = (0.5, 3.0)

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name} = {[lo, hi]}: expected [min, max], finite, min <= max")

    def violation(self, gains: PidGains) -> str | None:
        for name in ("kp", "ki", "kd"):
            lo, hi = getattr(self, name)
            value = getattr(gains, name)
            if not lo <= value <= hi:
                return f"{name} = {value!r} outside the allowed [{lo:g}, {hi:g}]"
        return None


#: The study's gain sets.
HEURISTIC_GAINS = PidGains(kp=3.0, ki=3.0, kd=0.8)
PAPER_FPA_GAINS = PidGains(kp=6.0, ki=4.4613, kd=0.5)


@dataclass(frozen=True)
class PidConfig:
    """The law's settings; the sampling period is the loop's and is passed separately."""

    derivative_filter_s: float = 0.01
    derivative_on: DerivativeOn = "measurement"
    anti_windup: AntiWindup = "back-calculation"
    tracking_time_s: float = 0.1
    output_min_volts: float = -5.0
    output_max_volts: float = 5.0

    def __post_init__(self) -> None:
        if not self.derivative_filter_s >= 0:
            raise ValueError(f"derivative_filter_s = {self.derivative_filter_s!r}: expected >= 0")
        if not self.tracking_time_s > 0:
            raise ValueError(f"tracking_time_s = {self.tracking_time_s!r}: expected > 0")
        if not self.output_min_volts < self.output_max_volts:
            raise ValueError("output_min_volts must be below output_max_volts")
        if self.derivative_on not in ("measurement", "error"):
            raise ValueError(f"derivative_on = {self.derivative_on!r}: expected 'measurement' or 'error'")
        if self.anti_windup not in ("back-calculation", "clamp", "none"):
            raise ValueError(
                f"anti_windup = {self.anti_windup!r}: expected 'back-calculation', 'clamp' or 'none'"
            )


ANTI_WINDUP_NONE = 0
ANTI_WINDUP_CLAMP = 1
ANTI_WINDUP_BACK_CALCULATION = 2
_ANTI_WINDUP_CODES = {"none": ANTI_WINDUP_NONE, "clamp": ANTI_WINDUP_CLAMP, "back-calculation": ANTI_WINDUP_BACK_CALCULATION}


class PidLaw(NamedTuple):
    """The law's constants, derived once from a PidConfig and the period."""

    h: float
    alpha: float
    beta: float
    on_error: bool
    anti_windup: int
    tracking_gain: float
    lo: float
    hi: float


def pid_law(config: PidConfig, period_s: float) -> PidLaw:
    if not period_s > 0:
        raise ValueError(f"period_s = {period_s!r}: expected > 0")
    alpha = config.derivative_filter_s / (config.derivative_filter_s + period_s)
    return PidLaw(
        h=period_s,
        alpha=alpha,
        beta=(1.0 - alpha) / period_s,
        on_error=config.derivative_on == "error",
        anti_windup=_ANTI_WINDUP_CODES[config.anti_windup],
        tracking_gain=period_s / config.tracking_time_s,
        lo=config.output_min_volts,
        hi=config.output_max_volts,
    )


def pid_step(
    law: PidLaw, kp: float, ki: float, kd: float,
    integral: float, derivative: float, previous_x: float, r: float, y: float,
) -> tuple[float, float, float, float, float, float, float, bool]:
    """One sample of the law: (u, integral, derivative, x, e, p, d, saturated) from the state
    and r, y; p and d are the output's P and D terms (its I term is the `integral` passed in),
    `saturated` says that their sum was clipped.

    Plain arithmetic on floats, so that the offline tuner compiles this very function with
    numba for its population loop; `previous_x` NaN means "no previous sample" (no kick at start).
    """
    e = r - y
    x = e if law.on_error else -y
    if previous_x != previous_x:
        previous_x = x
    derivative = law.alpha * derivative + law.beta * (x - previous_x)
    p = kp * e
    d = kd * derivative
    unsaturated = p + integral + d
    u = law.lo if unsaturated < law.lo else law.hi if unsaturated > law.hi else unsaturated
    saturated = unsaturated < law.lo or unsaturated > law.hi
    increment = ki * law.h * e
    if law.anti_windup == ANTI_WINDUP_BACK_CALCULATION:
        increment += law.tracking_gain * (u - unsaturated)
    elif law.anti_windup == ANTI_WINDUP_CLAMP:
        if (unsaturated > law.hi and e > 0.0) or (unsaturated < law.lo and e < 0.0):
            increment = 0.0
    return u, integral + increment, derivative, x, e, p, d, saturated


def bumpless_integral(
    law: PidLaw, integral: float, derivative: float, last_error: float,
    old: PidGains, new: PidGains,
) -> float:
    """The integral that keeps the next output, for an unchanged input, what `old` would give.

    With r and y unchanged the next sample has e = last error and d = alpha · d (the filter
    decays): the shift cancels the change of Kp e + Kd d there. Ki needs nothing: I is in volts.
    """
    return integral + (old.kp - new.kp) * last_error + (old.kd - new.kd) * law.alpha * derivative


class Pid:
    """The scalar controller of the control loop."""

    def __init__(self, gains: PidGains, config: PidConfig, period_s: float) -> None:
        self.config = config
        self.law = pid_law(config, period_s)
        self.gains = gains
        self.reset()

    def update(self, r: float, y: float) -> float:
        """The output for r, y; its terms stay in `p_volts`, `i_volts`, `d_volts`, `saturated`."""
        if not (math.isfinite(r) and math.isfinite(y)):
            raise NonFiniteInput(f"PID input not finite: r = {r!r}, y = {y!r}")
        g = self.gains
        self.i_volts = self._integral
        (u, self._integral, self._derivative, self._previous_x, self._last_error,
         self.p_volts, self.d_volts, self.saturated) = pid_step(
            self.law, g.kp, g.ki, g.kd, self._integral, self._derivative, self._previous_x, r, y
        )
        return u

    def set_gains(self, gains: PidGains) -> None:
        """Bumpless: the next output, for the same inputs, equals what the old gains would give."""
        self._integral = bumpless_integral(self.law, self._integral, self._derivative, self._last_error, self.gains, gains)
        self.gains = gains

    def resync(self) -> None:
        """After a gap in the samples (a missed sample, skipped periods), the next derivative
        starts afresh rather than differencing across the gap as if one period had passed."""
        self._previous_x = math.nan

    def reset(self) -> None:
        self._integral = 0.0
        self._derivative = 0.0
        self._previous_x = math.nan
        self._last_error = 0.0
        self.p_volts = self.i_volts = self.d_volts = math.nan  # the last update's terms: none yet
        self.saturated = False

    @property
    def integral_volts(self) -> float:
        return self._integral
