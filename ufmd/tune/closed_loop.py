"""The rig in closed loop with the PID, for a whole population of gain sets at once.

The daemon running on the simulated rig, cycle for cycle, from the very step functions the two
run (numba compiles the function objects; nothing is rewritten here): measure (the hub angle
plus the output disturbance through the encoder, the tip acceleration through the
accelerometer's range: ufmd.rig_model) → the supervisor's checks (ufmd.checks.check_sample) →
the PID law (ufmd.pid.pid_step) → the DAC (ufmd.rig_model) → the ARX plant one sample on, with
the input disturbance (ufmd.rig_model), and the link's flexible mode (hal_sim.flex.flex_step). A
candidate that would fault the daemon, or diverges, is marked and its run stops there: gains
that trip the rig's supervisor are no gains for the rig. (Not modelled: measurement noise, and
what no gains can cause: the faults the simulated rig injects, lost samples, a late host.)

A population of ten is far too small for numpy to pay for itself step by step, hence numba.
Offline tools only: the daemon never imports this module.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numba
import numpy as np

from hal_sim.flex import FlexCoefficients, FlexConfig, flex_coefficients, flex_step
from hal_sim.simhal import SimRigConfig, model_at_period
from ufmd import rig_model
from ufmd.arx import ArxModel
from ufmd.checks import FAULT_NONE, SafetyConfig, SampleLimits, check_sample, sample_limits
from ufmd.pid import PidConfig, PidLaw, pid_law, pid_step
from ufmd.reference import Disturbance, Reference, bang_bang
from ufmd.rig_model import ArxCoefficients, DacLaw

#: The step functions the closed loop compiles in, from the modules the daemon and SimHal run.
LAWS: tuple[Callable[..., object], ...] = (
    pid_step, flex_step, check_sample, rig_model.encoder_angle_rad, rig_model.accel_reading,
    rig_model.dac_output_volts, rig_model.arx_step,
)
_pid_step, _flex_step, _check_sample, _encoder_angle_rad, _accel_reading, _dac_output_volts, _arx_step = (
    numba.njit(cache=True)(law) for law in LAWS
)

#: A hub angle beyond this (rad) ends a candidate's run: it has diverged.
DIVERGED_RAD = 1e3


@dataclass(frozen=True)
class Rig:
    """What the tuner simulates: the plant and the rig's sensor and actuator as SimHal has them."""

    model: ArxModel
    encoder_counts_per_rev: int = 0  # 0: an ideal angle sensor
    dac_range_volts: tuple[float, float] = (-10.0, 10.0)
    dac_bits: int = 0  # 0: an ideal DAC (saturation at its range only)
    disturbance: Disturbance = field(default_factory=Disturbance)
    flex: FlexConfig = field(default_factory=FlexConfig)
    accel_range_mps2: float = math.inf  # the tip accelerometer's range; reaching it faults the daemon
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    @classmethod
    def like_sim(cls, model: ArxModel, sim: SimRigConfig = SimRigConfig(), safety: SafetyConfig = SafetyConfig()) -> Rig:
        """The simulated rig's sensors, DAC, flexible mode and disturbance around `model`, and
        the supervisor's limits."""
        return cls(model, sim.encoder_counts_per_rev, sim.dac_range_volts, sim.dac_bits, sim.disturbance,
                   sim.flex, sim.accel_range_mps2, safety)


@dataclass(frozen=True)
class Scenario:
    reference: Reference = field(default_factory=bang_bang)
    duration_s: float = 21.0
    pid: PidConfig = field(default_factory=PidConfig)
    period_s: float = 0.01

    @property
    def samples(self) -> int:
        return round(self.duration_s / self.period_s)

    def times(self) -> np.ndarray:
        return np.arange(self.samples) * self.period_s


@dataclass(frozen=True)
class ClosedLoopRun:
    t_s: np.ndarray  # (N,)
    r_rad: np.ndarray  # (N,)
    y_rad: np.ndarray  # (P, N): the measured hub angle, as the daemon records it; NaN after divergence
    u_volts: np.ndarray  # (P, N): the PID output, as the daemon records it
    applied_volts: np.ndarray  # (P, N): what the DAC put out
    diverged: np.ndarray  # (P,) bool: the run left all bounds
    faulted: np.ndarray  # (P,) bool: the daemon's supervisor would have latched a fault

    @property
    def failed(self) -> np.ndarray:
        return self.diverged | self.faulted


def simulate(rig: Rig, scenario: Scenario, gains: np.ndarray) -> ClosedLoopRun:
    """Closed-loop runs for each row (kp, ki, kd) of `gains`, from rest."""
    gains = np.ascontiguousarray(np.atleast_2d(np.asarray(gains, dtype=float)))
    if gains.ndim != 2 or gains.shape[1] != 3:
        raise ValueError(f"gains must be (P, 3) rows of kp, ki, kd; got shape {gains.shape}")
    model = model_at_period(rig.model, scenario.period_s, resample=True)
    t = scenario.times()
    r = np.array([scenario.reference.value(float(x)) for x in t])
    d_in = np.array([rig.disturbance.input_volts(float(x)) for x in t])
    d_out = np.array([rig.disturbance.output_rad(float(x)) for x in t])
    counts = rig.encoder_counts_per_rev
    limits = sample_limits(rig.safety, math.tau / counts if counts else 0.0,
                           (-rig.accel_range_mps2, rig.accel_range_mps2), scenario.period_s)
    arx = rig_model.arx_coefficients(model)
    p, n = gains.shape[0], len(t)
    y = np.empty((p, n))
    u = np.empty((p, n))
    applied = np.empty((p, n))
    diverged = np.zeros(p, dtype=np.bool_)
    faulted = np.zeros(p, dtype=np.bool_)
    _run(
        ArxCoefficients(np.array(arx.neg_a), np.array(arx.b), arx.first_u), rig_model.arx_history_lengths(model),
        gains, t, r, d_in, d_out, pid_law(scenario.pid, scenario.period_s),
        flex_coefficients(rig.flex, scenario.period_s), limits, counts / (2.0 * math.pi),
        rig.accel_range_mps2, rig_model.dac_law(rig.dac_range_volts, rig.dac_bits), y, u, applied, diverged, faulted,
    )
    return ClosedLoopRun(t, r, y, u, applied, diverged, faulted)


@numba.njit(cache=True)
def _forget_from(k, y, u, applied):  # pragma: no cover - compiled
    """From sample k on, a run that faulted or diverged has no trajectory: NaN."""
    y[k:] = np.nan
    u[k:] = np.nan
    applied[k:] = np.nan


def laws_key(laws: tuple[Callable[..., object], ...]) -> str:
    """A digest of the files the laws are defined in: their code and the constants they read."""
    files = sorted({law.__code__.co_filename for law in laws})
    return hashlib.sha256(b"".join(Path(name).read_bytes() for name in files)).hexdigest()


def _compile_run(key: str):  # pragma: no cover - compiled
    """The population loop, compiled once for each version of the laws it calls.

    numba's cache knows a compiled function by its own file and code, not by the functions it calls
    from other files (a documented limit of its cache): a check edited in ufmd.checks would reach
    the tuner only once this file changed. It does know a closure by the values it captures, so
    the loop captures `key`, the digest of the laws' files: another version of a law is another
    entry in the cache, compiled afresh.
    """

    @numba.njit(cache=True)
    def run(arx: ArxCoefficients, history_lengths, gains, t, r, d_in, d_out, law: PidLaw, flex: FlexCoefficients,
             limits: SampleLimits, counts_per_rad, accel_range, dac: DacLaw, y_out, u_out, applied_out, diverged,
             faulted):
        key  # captured: part of the cache's key for this function (see above)
        for p in range(gains.shape[0]):
            kp, ki, kd = gains[p, 0], gains[p, 1], gains[p, 2]
            y_hist = np.zeros(history_lengths[0])  # y(k), y(k-1), ...
            u_hist = np.zeros(history_lengths[1])  # u(k), u(k-1), ...
            integral, derivative, previous_x = 0.0, 0.0, np.nan
            w, v, theta1, theta2, accel = 0.0, 0.0, 0.0, 0.0, 0.0
            y = 0.0
            last_angle, last_t, unchanged, stale = np.nan, np.nan, 0, 0
            u = 0.0  # the output before the first cycle: the safe value
            for k in range(r.shape[0]):
                measured = _encoder_angle_rad(y + d_out[k], counts_per_rad)
                reading, saturated = _accel_reading(accel, accel_range)
                fault, last_angle, last_t, unchanged, stale = _check_sample(
                    limits, last_angle, last_t, unchanged, stale, t[k], measured, reading, False, saturated, u)
                if fault != FAULT_NONE:
                    faulted[p] = True
                    _forget_from(k, y_out[p], u_out[p], applied_out[p])
                    break
                u, integral, derivative, previous_x = _pid_step(
                    law, kp, ki, kd, integral, derivative, previous_x, r[k], measured)[:4]
                volts = _dac_output_volts(dac, u)
                y_out[p, k] = measured
                u_out[p, k] = u
                applied_out[p, k] = volts
                y = _arx_step(arx, y_hist, u_hist, volts + d_in[k])
                w, v, accel = _flex_step(flex, w, v, y, theta1, theta2)
                theta2, theta1 = theta1, y
                if not abs(y) < DIVERGED_RAD:  # diverged (or NaN): the rest of this run means nothing
                    diverged[p] = True
                    _forget_from(k + 1, y_out[p], u_out[p], applied_out[p])
                    break

    return run


_run = _compile_run(laws_key(LAWS))
