"""The hardware contract every DAQ driver and the simulated rig implement.

Modelled on python-can's BusABC and interface registry: one abstract class, one module per
backend, and a table that picks a backend by name from the configuration, imported only when
chosen (so a rig without python-can installed can still run the serial driver, and so on).

The lifecycle follows ros2_control: `open()` once, then each cycle `read()` → (the loop
computes) → `write(volts)`, and `safe()` whenever anything goes wrong; `close()` at the end.
"""

from __future__ import annotations

import abc
import importlib
import math
from dataclasses import dataclass
from typing import Any, Mapping

# Status bits a backend may set in Sample.status (the device's own view of its health).
STATUS_OK = 0
STATUS_DEVICE_SAFE = 1 << 0  # the device itself holds its output at the safe value
STATUS_ACCEL_SATURATED = 1 << 1
STATUS_ENCODER_FAULT = 1 << 2


class HalError(Exception):
    """A hardware fault; the message says what failed.

    `transient` says whether the error costs one sample (a frame late or damaged: the loop counts
    it against its miss budget) or says the device cannot be trusted (the loop latches a fault).
    """

    transient = False


class HalTimeout(HalError):
    """The device did not answer within the exchange's deadline."""

    transient = True


class HalDisconnected(HalError):
    """The device or its link is gone."""


class HalCorruptFrame(HalError):
    """A frame arrived damaged (CRC, framing, length) or out of sequence."""

    transient = True


class HalOutOfRange(HalError):
    """A value is outside what the device can measure or produce."""


class HalWriteError(HalError):
    """The output could not be applied."""


@dataclass(frozen=True, slots=True)
class Sample:
    t_s: float  # the backend's acquisition time (its own monotonic clock)
    hub_angle_rad: float
    tip_accel_mps2: float
    status: int = STATUS_OK


@dataclass(frozen=True)
class HalInfo:
    name: str
    encoder_counts_per_rev: int
    hub_angle_range_rad: tuple[float, float]
    accel_range_mps2: tuple[float, float]
    dac_range_volts: tuple[float, float]
    dac_resolution_volts: float
    safe_volts: float = 0.0
    watchdog_s: float | None = None  # the device's own watchdog: its output goes safe this long after the last frame

    @classmethod
    def symmetric(
        cls, name: str, encoder_counts_per_rev: int, hub_angle_range_rad: float, accel_range_mps2: float,
        dac_range_volts: tuple[float, float], dac_bits: int, watchdog_s: float | None = None,
    ) -> HalInfo:
        """A device whose angle and acceleration ranges are ± a bound, with a bipolar DAC of
        `dac_bits` (its resolution is the range over 2**bits; 0 V is a code)."""
        lo, hi = dac_range_volts
        return cls(
            name=name,
            encoder_counts_per_rev=encoder_counts_per_rev,
            hub_angle_range_rad=(-hub_angle_range_rad, hub_angle_range_rad),
            accel_range_mps2=(-accel_range_mps2, accel_range_mps2),
            dac_range_volts=(lo, hi),
            dac_resolution_volts=(hi - lo) / 2**dac_bits,
            safe_volts=0.0,
            watchdog_s=watchdog_s,
        )

    @property
    def encoder_resolution_rad(self) -> float:
        return math.tau / self.encoder_counts_per_rev


class Hal(abc.ABC):
    """A DAQ: encoder (hub angle), accelerometer (tip) and motor DAC."""

    info: HalInfo

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire the device; after this, read/write work and the output is at its safe value."""

    @abc.abstractmethod
    def read(self) -> Sample:
        """The newest sample; raises a HalError subclass if none can be had in time."""

    @abc.abstractmethod
    def write(self, volts: float) -> None:
        """Apply `volts` to the motor (within info.dac_range_volts, or HalOutOfRange)."""

    @abc.abstractmethod
    def safe(self) -> None:
        """Drive the output to info.safe_volts as far as possible. Never raises."""

    @abc.abstractmethod
    def close(self) -> None:
        """Leave the output safe and release the device. Idempotent."""

    def __enter__(self) -> Hal:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Backend name → (module, class). Each class has `from_config(section: Mapping, **context)`.
BACKENDS: Mapping[str, tuple[str, str]] = {
    "sim": ("hal_sim.simhal", "SimHal"),
    "serial": ("drivers.serial_daq", "SerialDaq"),
    "can": ("drivers.can_daq", "CanDaq"),
}


def backend_class(name: str) -> Any:
    try:
        module_name, class_name = BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown HAL backend {name!r}; known: {', '.join(sorted(BACKENDS))}") from None
    return getattr(importlib.import_module(module_name), class_name)
