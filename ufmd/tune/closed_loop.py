"""The rig in closed loop with the PID, for a whole population of gain sets at once.

The same arithmetic as the daemon running on the simulated rig, cycle for cycle: measure
(encoder quantisation of the hub angle plus the output disturbance) → the supervisor's checks
that gains can trip (tip accelerometer saturation, through the link's flexible mode; hub angle
limits; jumps) → the PID law of ufmd.pid.pid_step → the DAC (saturation and quantisation) →
the ARX plant one sample on, with the input disturbance. A candidate that would fault the
daemon, or diverges, is marked and its run stops there: gains that trip the rig's supervisor
are no gains for the rig. (Not modelled: measurement noise, the stuck-encoder and staleness
checks, which gains cannot trip.)

A population of ten is far too small for numpy to pay for itself step by step, so the time
loop is compiled with numba, from the very `pid_step` and `flex_step` the daemon and the
simulated rig run (numba compiles the function objects; nothing is rewritten). Offline tools
only: the daemon never imports this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from hal_sim.flex import FlexCoefficients, FlexConfig, flex_coefficients, flex_step
from hal_sim.simhal import SimRigConfig, model_at_period
from ufmd.arx import ArxModel
from ufmd.pid import PidConfig, PidLaw, pid_law, pid_step
from ufmd.reference import Disturbance, Reference, bang_bang
from ufmd.safety import SafetyConfig, jump_limit_rad

_pid_step = numba.njit(cache=True)(pid_step)
_flex_step = numba.njit(cache=True)(flex_step)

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
    lo, hi = rig.dac_range_volts
    dac_step = (hi - lo) / 2**rig.dac_bits if rig.dac_bits else 0.0
    counts_per_rad = rig.encoder_counts_per_rev / (2.0 * math.pi) if rig.encoder_counts_per_rev else 0.0
    resolution = 1.0 / counts_per_rad if counts_per_rad else 0.0
    limits = np.array([
        rig.safety.hub_angle_min_rad, rig.safety.hub_angle_max_rad,
        jump_limit_rad(rig.safety, resolution, scenario.period_s), rig.accel_range_mps2,
    ])
    p, n = gains.shape[0], len(t)
    y = np.empty((p, n))
    u = np.empty((p, n))
    applied = np.empty((p, n))
    diverged = np.zeros(p, dtype=np.bool_)
    faulted = np.zeros(p, dtype=np.bool_)
    _run(
        np.array([-a for a in model.a]), np.array(model.b), model.nk, gains, r, d_in, d_out,
        pid_law(scenario.pid, scenario.period_s), flex_coefficients(rig.flex, scenario.period_s), limits,
        counts_per_rad, lo, hi, dac_step, 2**rig.dac_bits - 1, y, u, applied, diverged, faulted,
    )
    return ClosedLoopRun(t, r, y, u, applied, diverged, faulted)


@numba.njit(cache=True)
def _forget_from(k, y, u, applied):  # pragma: no cover - compiled
    """From sample k on, a run that faulted or diverged has no trajectory: NaN."""
    y[k:] = np.nan
    u[k:] = np.nan
    applied[k:] = np.nan


@numba.njit(cache=True)
def _run(neg_a, b, nk, gains, r, d_in, d_out, law: PidLaw, flex: FlexCoefficients, limits, counts_per_rad,
         dac_lo, dac_hi, dac_step, dac_max_code, y_out, u_out, applied_out, diverged, faulted):  # pragma: no cover
    na, nb = neg_a.shape[0], b.shape[0]
    first_u = nk - 1
    angle_lo, angle_hi, max_step, accel_range = limits[0], limits[1], limits[2], limits[3]
    for p in range(gains.shape[0]):
        kp, ki, kd = gains[p, 0], gains[p, 1], gains[p, 2]
        y_hist = np.zeros(na)  # y(k), y(k-1), ...
        u_hist = np.zeros(nk - 1 + nb)  # u(k), u(k-1), ...
        integral, derivative, previous_x = 0.0, 0.0, np.nan
        w, v, theta1, theta2, accel = 0.0, 0.0, 0.0, 0.0, 0.0
        y = 0.0
        previous_measured = np.nan
        for k in range(r.shape[0]):
            theta = y + d_out[k]
            measured = round(theta * counts_per_rad) / counts_per_rad if counts_per_rad > 0.0 else theta
            # The supervisor's checks, in its order: accelerometer, angle limits, jump.
            if (not abs(accel) < accel_range or not angle_lo <= measured <= angle_hi
                    or abs(measured - previous_measured) > max_step):
                faulted[p] = True
            previous_measured = measured
            if faulted[p]:
                _forget_from(k, y_out[p], u_out[p], applied_out[p])
                break
            u, integral, derivative, previous_x = _pid_step(
                law, kp, ki, kd, integral, derivative, previous_x, r[k], measured)[:4]
            if dac_step > 0.0:
                volts = dac_lo + min(round((u - dac_lo) / dac_step), dac_max_code) * dac_step
            else:
                volts = min(max(u, dac_lo), dac_hi)
            y_out[p, k] = measured
            u_out[p, k] = u
            applied_out[p, k] = volts
            for i in range(u_hist.shape[0] - 1, 0, -1):
                u_hist[i] = u_hist[i - 1]
            u_hist[0] = volts + d_in[k]
            y_next = 0.0
            for i in range(na):
                y_next += neg_a[i] * y_hist[i]
            for j in range(nb):
                y_next += b[j] * u_hist[first_u + j]
            for i in range(na - 1, 0, -1):
                y_hist[i] = y_hist[i - 1]
            if na > 0:
                y_hist[0] = y_next
            y = y_next
            w, v, accel = _flex_step(flex, w, v, y, theta1, theta2)
            theta2, theta1 = theta1, y
            if not abs(y) < DIVERGED_RAD:  # diverged (or NaN): the rest of this run means nothing
                diverged[p] = True
                _forget_from(k + 1, y_out[p], u_out[p], applied_out[p])
                break
