"""SimHal: the rig in software, behind the same contract as the DAQ drivers.

The plant runs, one model sample per loop period, up to the cycle time each `read(cycle_t_s)`
is given (time 0 is the first read after `open()`), so a late or skipped cycle lets the plant run
on as the real arm would.

The study's disturbance belongs to its experiment: it acts while the motor is driven, on a clock
that starts at the first write after the output was safe (the start of a run), so that 17 s into
each run it steps in as in the study, and a rig left IDLE for hours stays where it is. The model must
run at its own period: a model identified at another Ts is resampled by zero-order hold, or
refused, never run at the wrong rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, ClassVar

import numpy as np

from hal_sim.faults import FaultInjector, ScheduledFault
from hal_sim.flex import FlexConfig, FlexibleMode
from hal_sim.plant import ArxPlant
from ufmd.arx import ArxModel, ModelError, load_model
from ufmd.hal import (
    STATUS_ACCEL_SATURATED,
    STATUS_DEVICE_SAFE,
    STATUS_ENCODER_FAULT,
    STATUS_OK,
    DeviceRanges,
    Hal,
    HalDisconnected,
    HalOutOfRange,
    HalTimeout,
    HalWriteError,
    Sample,
)
from ufmd.reference import Disturbance
from ufmd.rig_model import accel_reading, dac_law, dac_output_volts, encoder_angle_rad

#: Most model samples one read() will catch up on (a stalled process must not hang in here).
MAX_CATCH_UP_SAMPLES = 100_000


@dataclass(frozen=True)
class SimRigConfig(DeviceRanges):
    """The [sim] table: the rig's hardware (DeviceRanges' keys), its model, noise and faults."""

    model: str = "paper-fpa2"  # a preset name or a model file
    resample: bool = True  # ZOH-resample a model whose Ts differs from the loop period (else refuse)
    angle_noise_rad: float = 0.0  # std, added before quantisation
    accel_noise_mps2: float = 0.02  # std
    seed: int = 0
    flex: FlexConfig = field(default_factory=FlexConfig)
    disturbance: Disturbance = field(default_factory=Disturbance)
    faults: tuple[ScheduledFault, ...] = ()  # [[sim.faults]]: faults on the rig's clock

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("angle_noise_rad", "accel_noise_mps2"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected >= 0")


def model_at_period(model: ArxModel, period_s: float, resample: bool) -> ArxModel:
    if math.isclose(model.ts_s, period_s, rel_tol=1e-9):
        return model
    if not resample:
        raise ModelError(
            f"model {model.name or ''} has Ts = {model.ts_s:g} s but the loop period is {period_s:g} s; "
            "set resample = true to resample it by zero-order hold, or use a model identified at "
            "the loop's period"
        )
    return model.resampled(period_s)


class SimHal(Hal):
    config_type: ClassVar[type] = SimRigConfig

    def __init__(self, config: SimRigConfig, period_s: float, model: ArxModel | None = None) -> None:
        self.config = config
        base = model if model is not None else load_model(config.model)
        self.model = model_at_period(base, period_s, config.resample)
        self.period_s = period_s
        self.faults = FaultInjector()
        self.info = config.info("sim")
        self._dac = dac_law(config.dac_range_volts, config.dac_bits)
        self._counts_per_rad = config.encoder_counts_per_rev / (2.0 * math.pi)
        self._plant = ArxPlant(self.model)
        self._flex = FlexibleMode(config.flex, self.model.ts_s)
        self._rng = np.random.default_rng(config.seed)
        self._open = False
        self._reset_state()

    def _reset_state(self) -> None:
        self._plant.reset()
        self._flex.reset()
        self._k = 0  # model samples since open
        self._t0_s: float | None = None  # the cycle time of the first read since open: the plant's 0
        self._accel = 0.0
        self._encoder_rad = 0.0  # the encoder's last reading (a stuck encoder keeps it)
        self._sample_t_s = 0.0  # the last sample's time (a stale sample repeats it)
        self.faults.clear()
        # (time, fault, on) in time order: what the fault schedule does next
        self._fault_events = sorted(
            [(f.at_s, i, f, True) for i, f in enumerate(self.config.faults)]
            + [(f.at_s + f.duration_s, i, f, False) for i, f in enumerate(self.config.faults) if f.duration_s > 0],
            key=lambda e: (e[0], e[1]),
        )
        self._run_start_k = 0  # the model sample of the first write since the output was safe
        self.applied_volts = self.info.safe_volts  # what the motor sees (after the DAC)
        self.output_is_safe = True
        self.writes = 0
        self.safes = 0

    # -- the contract -----------------------------------------------------------------------

    def open(self) -> None:
        self._reset_state()
        self._open = True

    def read(self, cycle_t_s: float) -> Sample:
        if not self._open:
            raise HalDisconnected("sim: read() on a closed device")
        faults = self.faults
        self._advance(cycle_t_s)
        t_s = self._k * self.model.ts_s
        while self._fault_events and self._fault_events[0][0] <= t_s:
            _, _, fault, on = self._fault_events.pop(0)
            faults.switch(fault, on)
        if faults.read_times_out:
            raise HalTimeout("sim: no sample within the read deadline (injected)")
        if faults.sample_stale:
            t_s = self._sample_t_s
        self._sample_t_s = t_s
        theta = self._plant.y + self._disturbance(self.config.disturbance.output_rad)
        if self.config.angle_noise_rad:
            theta += self.config.angle_noise_rad * float(self._rng.standard_normal())
        if not faults.encoder_stuck:
            self._encoder_rad = encoder_angle_rad(theta, self._counts_per_rad)
        angle = self._encoder_rad + faults.encoder_offset_rad
        status = STATUS_DEVICE_SAFE if self.output_is_safe else STATUS_OK
        accel, saturated = accel_reading(
            self._accel + self.config.accel_noise_mps2 * float(self._rng.standard_normal()), self.config.accel_range_mps2
        )
        if faults.accel == "nan":
            accel, saturated = math.nan, False
        elif faults.accel == "saturated":
            accel, saturated = self.config.accel_range_mps2, True
        if saturated:
            status |= STATUS_ACCEL_SATURATED
        if faults.encoder_fault:
            status |= STATUS_ENCODER_FAULT
        return Sample(t_s, angle, accel, status)

    def write(self, volts: float) -> None:
        if not self._open:
            raise HalDisconnected("sim: write() on a closed device")
        if self.faults.dac_fails:
            raise HalWriteError("sim: DAC write failed (injected)")
        lo, hi = self.info.dac_range_volts
        if not (lo <= volts <= hi):
            raise HalOutOfRange(f"sim: {volts!r} V outside the DAC range [{lo}, {hi}] V")
        self.applied_volts = dac_output_volts(self._dac, volts)
        if self.output_is_safe:
            self._run_start_k = self._k
        self.output_is_safe = False
        self.writes += 1

    def safe(self) -> None:
        self.applied_volts = self.info.safe_volts
        self.output_is_safe = True
        self.safes += 1

    def close(self) -> None:
        self.safe()
        self._open = False

    # -- the plant --------------------------------------------------------------------------

    def _advance(self, cycle_t_s: float) -> None:
        """Run the plant up to the cycle time `cycle_t_s`, one model sample per loop period."""
        if self._t0_s is None:
            self._t0_s = cycle_t_s
        target = max(self._k, int(math.floor((cycle_t_s - self._t0_s) / self.period_s + 1e-6)))
        if target - self._k > MAX_CATCH_UP_SAMPLES:
            self._k = target - MAX_CATCH_UP_SAMPLES
        input_volts = self.config.disturbance.input_volts
        while self._k < target:
            u = self.applied_volts + self._disturbance(input_volts)
            theta = self._plant.step(u)
            self._accel = self._flex.step(theta)
            self._k += 1

    def _disturbance(self, part: Callable[[float], float]) -> float:
        """The disturbance's input or output part now: none while the output is safe."""
        if self.output_is_safe:
            return 0.0
        return part((self._k - self._run_start_k) * self.model.ts_s)

    @property
    def hub_angle_rad(self) -> float:
        """The true (unmeasured) hub angle, for tests."""
        return self._plant.y
