"""The simulated rig's arithmetic, as pure step functions for the simulator and the tuner.

SimHal (hal_sim.simhal, with hal_sim.plant) calls these on Python floats each sample; the tuner's
closed loop (ufmd.tune.closed_loop) compiles these very functions with numba and runs them over a
population of gain sets, so that the two are one rig: the encoder's quantisation, the tip
accelerometer's range, the DAC's saturation and quantisation, and the ARX plant one sample on.
(The link's flexible mode is hal_sim.flex.flex_step; the PID, ufmd.pid.pid_step; the
supervisor's checks, ufmd.checks.check_sample.) Hence plain arithmetic, no calls between the
functions here (numba compiles each function object alone); the ARX histories are sequences
updated in place: Python lists in SimHal, numpy arrays in the tuner.
"""

from __future__ import annotations

import math
from typing import MutableSequence, NamedTuple, Sequence

from ufmd.arx import ArxModel, ModelError


def encoder_angle_rad(theta_rad: float, counts_per_rad: float) -> float:
    """The angle an encoder with `counts_per_rad` reports for the true angle `theta_rad`: the
    nearest count (a half count to the even one). `counts_per_rad` 0: an ideal angle sensor."""
    if counts_per_rad > 0.0:
        return round(theta_rad * counts_per_rad) / counts_per_rad
    return theta_rad


def accel_reading(accel_mps2: float, range_mps2: float) -> tuple[float, bool]:
    """What an accelerometer of ± `range_mps2` reports for `accel_mps2`, and whether it is
    saturated: at or beyond its range it reads the end of the range."""
    if abs(accel_mps2) >= range_mps2:
        return math.copysign(range_mps2, accel_mps2), True
    return accel_mps2, False


class DacLaw(NamedTuple):
    """A DAC of `bits` over [min_volts, max_volts]: codes 0 .. 2**bits - 1, `step_volts` apart
    (a bipolar DAC's top code is max_volts - step, and 0 V is a code)."""

    min_volts: float
    max_volts: float
    step_volts: float  # 0: an ideal DAC, which only saturates
    max_code: int


def dac_law(range_volts: tuple[float, float], bits: int) -> DacLaw:
    """The DAC of `bits` over `range_volts`; `bits` 0: an ideal one, which only saturates."""
    lo, hi = range_volts
    return DacLaw(lo, hi, (hi - lo) / 2**bits if bits else 0.0, 2**bits - 1)


def dac_output_volts(d: DacLaw, volts: float) -> float:
    """What the DAC puts out when commanded `volts`: clipped to its range, then its nearest code
    (a half step to the even code), the top code for the top of the range."""
    lo, hi, step, max_code = d
    clipped = lo if volts < lo else hi if volts > hi else volts
    if step > 0.0:
        code = round((clipped - lo) / step)
        return lo + (code if code < max_code else max_code) * step
    return clipped


class ArxCoefficients(NamedTuple):
    """An ARX model in the form its step takes: y(k+1) = sum neg_a[i] y(k-i) + sum b[j] u(k+1-nk-j)."""

    neg_a: Sequence[float]  # -a1, -a2, ...
    b: Sequence[float]
    first_u: int  # nk - 1: where u(k+1-nk) stands in the input history


def arx_coefficients(model: ArxModel) -> ArxCoefficients:
    """The step's form of `model`, whose delay must be at least one sample (a plant whose y(k)
    depended on u(k) could not be sampled before it is driven)."""
    if model.nk < 1:
        raise ModelError("the simulated rig needs nk >= 1: with nk = 0, y(k) would depend on u(k)")
    return ArxCoefficients(tuple(-a for a in model.a), model.b, model.nk - 1)


def arx_history_lengths(model: ArxModel) -> tuple[int, int]:
    """The lengths of the output and the input histories `arx_step` keeps for `model`."""
    return model.na, model.nk - 1 + model.nb


def arx_step(
    c: ArxCoefficients, y_history: MutableSequence[float], u_history: MutableSequence[float], u_volts: float
) -> float:
    """Apply u(k) = `u_volts` for one sample: y(k+1). The histories (newest first: y(k), y(k-1),
    ...; u(k), u(k-1), ..., zeros at rest) are moved on in place."""
    neg_a, b, first_u = c
    for i in range(len(u_history) - 1, 0, -1):
        u_history[i] = u_history[i - 1]
    u_history[0] = u_volts
    y_next = 0.0
    for i in range(len(neg_a)):
        y_next += neg_a[i] * y_history[i]
    for j in range(len(b)):
        y_next += b[j] * u_history[first_u + j]
    for i in range(len(y_history) - 1, 0, -1):
        y_history[i] = y_history[i - 1]
    if len(y_history) > 0:
        y_history[0] = y_next
    return y_next
