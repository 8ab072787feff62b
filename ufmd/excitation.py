"""An identification experiment as the loop plays it, and the judgement before it plays.

The excitation is computed whole when it is asked for (ufmd.reference.ExperimentConfig.volts),
so that the cycle only indexes it (ufmd.loop). Open loop, the motor voltage is the excitation;
closed loop, it is added to the PID's output. Every check of the supervisor stays active either
way, and a fault ends the experiment with the output safe.

Before it plays it is judged, as a reference is: its amplitude against the output limits
(ufmd.safety.output_violation, which the loop checks again), and, open loop, the hub angle that
the simulated twin's model predicts for it against the angle limits less `reference_margin_rad`
(room for the model's error). The study's plant is close to an integrator (a pole at 0.9986,
about 1.6 rad/s per volt), so an open-loop input makes the arm drift, and only the model can
say how far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ufmd.arx import ArxModel
from ufmd.checks import SafetyConfig
from ufmd.reference import NO_DISTURBANCE, Disturbance, ExperimentConfig
from ufmd.rig_model import arx_coefficients, arx_history_lengths, arx_step
from ufmd.safety import output_violation

if TYPE_CHECKING:  # ufmd.config imports the real-time set-up, which imports the loop, which imports this
    from ufmd.config import Config

#: After an open-loop excitation the output is safe (0 V) and the arm coasts: the prediction
#: follows it this long after the end, for the fast mode to settle.
COAST_S = 2.0


@dataclass(frozen=True)
class Excitation:
    """An experiment's excitation at the loop's period: one value in volts per cycle."""

    config: ExperimentConfig
    period_s: float
    volts: np.ndarray = field(compare=False, repr=False)

    @classmethod
    def of(cls, config: ExperimentConfig, period_s: float) -> Excitation:
        """The excitation of `config` (ValueError when it cannot be made at `period_s`)."""
        volts = np.ascontiguousarray(config.volts(period_s), dtype=np.float64)
        volts.setflags(write=False)
        return cls(config, period_s, volts)

    @property
    def name(self) -> str:
        return self.config.kind

    @property
    def open_loop(self) -> bool:
        return self.config.loop == "open"

    def describe(self) -> str:
        return self.config.describe()


def predicted_angle_rad(
    excitation: Excitation, model: ArxModel, start_rad: float = 0.0, disturbance: Disturbance = NO_DISTURBANCE,
) -> np.ndarray:
    """The hub angle in each cycle of the excitation played open loop, then of `COAST_S` at the
    safe 0 V, as `model` predicts it from rest at `start_rad` with the twin's `disturbance` (which
    acts while the motor is driven): the plant stepped as the simulated rig steps it."""
    if not math.isclose(model.ts_s, excitation.period_s, rel_tol=1e-9):
        raise ValueError(f"model {model.name}: Ts = {model.ts_s:g} s, not the loop's period {excitation.period_s:g} s")
    coefficients = arx_coefficients(model)
    y_length, u_length = arx_history_lengths(model)
    y_history, u_history = [0.0] * y_length, [0.0] * u_length
    driven = len(excitation.volts)
    volts = excitation.volts.tolist() + [0.0] * round(COAST_S / excitation.period_s)
    angle = np.empty(len(volts))
    y = 0.0
    for k, u_volts in enumerate(volts):
        t_s = k * excitation.period_s
        on = k < driven
        angle[k] = start_rad + y + (disturbance.output_rad(t_s) if on else 0.0)
        y = arx_step(coefficients, y_history, u_history, u_volts + (disturbance.input_volts(t_s) if on else 0.0))
    return angle


def angle_violation(
    excitation: Excitation, model: ArxModel, safety: SafetyConfig, start_rad: float = 0.0,
    disturbance: Disturbance = NO_DISTURBANCE,
) -> str | None:
    """Why the open-loop `excitation` would take the hub out of its limits less the reference
    margin, as `model` predicts it (None if it would not, or if it runs closed loop)."""
    if not excitation.open_loop:
        return None
    lo = safety.hub_angle_min_rad + safety.reference_margin_rad
    hi = safety.hub_angle_max_rad - safety.reference_margin_rad
    angle = predicted_angle_rad(excitation, model, start_rad, disturbance)
    outside = np.flatnonzero((angle < lo) | (angle > hi))
    if not outside.size:
        return None
    k = int(outside[0])
    return (
        f"experiment {excitation.describe()}: the {model.name or 'configured'} model predicts the hub angle at "
        f"{angle[k]:+.3f} rad {k * excitation.period_s:.2f} s in (from rest at {start_rad:+.3f} rad), outside "
        f"[{lo:.4g}, {hi:.4g}] rad (the hub angle limits [{safety.hub_angle_min_rad:g}, {safety.hub_angle_max_rad:g}] "
        f"rad less a margin of {safety.reference_margin_rad:g} rad); lower the amplitude or the clock period, repeat "
        "a PRBS inverted (inverse_repeat_clocks), or run it closed loop"
    )


class ExperimentJudge:
    """Judges experiments on the configuration's output and angle limits and its simulated twin
    ([sim] without its scheduled faults): the daemon its configured one at start-up, the bus
    each `cmd experiment` before it reaches the loop."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self._plant: tuple[ArxModel, Disturbance] | None = None  # the twin's, loaded at the first open-loop request

    def __call__(self, experiment: ExperimentConfig, start_rad: float) -> str | None:
        """Why `experiment` may not be played from rest at `start_rad` (None if it may)."""
        config = self.config
        limits = (config.pid.output_min_volts, config.pid.output_max_volts)
        refused = output_violation(experiment.extent(), experiment.describe(), limits)
        if refused is not None or experiment.loop != "open":
            return refused
        try:
            excitation = Excitation.of(experiment, config.loop.period_s)
        except ValueError as exc:
            return f"experiment {experiment.describe()}: {exc}"
        if not math.isfinite(start_rad):
            return (f"experiment {experiment.describe()}: the hub angle is not known (no sample yet), so its drift "
                    "cannot be predicted")
        if self._plant is None:
            from ufmd.config import twin_plant

            self._plant = twin_plant(config)
        model, disturbance = self._plant
        return angle_violation(excitation, model, config.safety, start_rad, disturbance)
