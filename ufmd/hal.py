"""The hardware contract every DAQ backend implements, and the registry that picks one by name.

Modelled on python-can's BusABC and interface registry: one abstract class, one module per
backend, and a table that picks a backend by the configuration's `[hal] backend`, imported only
when chosen (so a rig without python-can installed can still run the serial driver, and so on).
The lifecycle and the cycle follow ros2_control's hardware interface: `open()` once, then each
cycle `read(cycle_t_s)` → (the loop computes) → `write(volts)`, `safe()` whenever anything goes
wrong, `close()` at the end. `Hal` states the whole contract; tests/test_hal_contract.py checks it
on every backend.

A new backend (a Comedi or NI card, say) is a module with a `Hal` subclass whose `config_type`
holds its link's settings and a `DeviceRanges` for the rig's hardware, a line in `BACKENDS`, and
a factory in tests/hal_factories.py, which puts it under the contract suite.
"""

from __future__ import annotations

import abc
import importlib
import math
from dataclasses import dataclass, is_dataclass
from typing import Any, ClassVar, Mapping, Self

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
    """One cycle's measurements, in SI units, and the device's own view of its health."""

    t_s: float  # the backend's acquisition time (its own monotonic clock)
    hub_angle_rad: float
    tip_accel_mps2: float
    status: int = STATUS_OK


@dataclass(frozen=True)
class HalInfo:
    """What a backend measures and produces, known before it is opened (the supervisor's limits
    and the PID's output limits are checked against it)."""

    name: str
    encoder_counts_per_rev: int
    hub_angle_range_rad: tuple[float, float]
    accel_range_mps2: tuple[float, float]
    dac_range_volts: tuple[float, float]
    dac_resolution_volts: float
    safe_volts: float = 0.0
    watchdog_s: float | None = None  # the device's own watchdog: its output goes safe this long after the last frame

    @property
    def encoder_resolution_rad(self) -> float:
        """One encoder count, in rad."""
        return math.tau / self.encoder_counts_per_rev


@dataclass(frozen=True, kw_only=True)
class DeviceRanges:
    """What the rig's DAQ measures and produces, whatever backend carries it: its encoder,
    accelerometer and DAC. Kept apart from the settings of a backend's link (a port, a bus, its
    deadlines), so that every backend (the simulated rig, the DAQ boards, a Comedi or NI card)
    states the same hardware the same way: the DAQ drivers in a `ranges` sub-table
    ([serial.ranges]), the simulated rig in its own table ([sim])."""

    encoder_counts_per_rev: int = 8192
    dac_range_volts: tuple[float, float] = (-10.0, 10.0)
    dac_bits: int = 12  # a bipolar DAC of this many bits: its step is the range over 2**bits; 0 V is a code
    accel_range_mps2: float = 50.0  # the accelerometer's ± range
    hub_angle_range_rad: float = 2.0 * math.pi  # ± what the mechanics allow; the encoder is unwrapped without limit

    def __post_init__(self) -> None:
        if self.encoder_counts_per_rev < 1:
            raise ValueError(f"encoder_counts_per_rev = {self.encoder_counts_per_rev}: expected >= 1")
        lo, hi = self.dac_range_volts
        if not lo < hi:
            raise ValueError(f"dac_range_volts = {self.dac_range_volts}: expected (min, max) with min < max")
        if not 1 <= self.dac_bits <= 24:
            raise ValueError(f"dac_bits = {self.dac_bits}: expected 1..24")
        for name in ("accel_range_mps2", "hub_angle_range_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected > 0")

    def info(self, name: str, watchdog_s: float | None = None) -> HalInfo:
        """The HalInfo of backend `name` on this hardware (safe at 0 V)."""
        lo, hi = self.dac_range_volts
        return HalInfo(
            name=name,
            encoder_counts_per_rev=self.encoder_counts_per_rev,
            hub_angle_range_rad=(-self.hub_angle_range_rad, self.hub_angle_range_rad),
            accel_range_mps2=(-self.accel_range_mps2, self.accel_range_mps2),
            dac_range_volts=(lo, hi),
            dac_resolution_volts=(hi - lo) / 2**self.dac_bits,
            safe_volts=0.0,
            watchdog_s=watchdog_s,
        )


class Hal(abc.ABC):
    """A DAQ: encoder (hub angle), accelerometer (tip) and motor DAC.

    **Construction.** A backend declares `config_type`, the frozen dataclass its table of the
    daemon's configuration (named as the backend, e.g. [serial]) is built into, and is made by
    `from_config(config, period_s=...)`, which calls `cls(config, period_s)`: the constructor
    checks the table against the loop period, sets `info` and does no I/O, since the daemon
    builds the backend first, checks the PID's output limits against its `info`, then opens it.

    **Errors.** A failure of the device or its link raises a `HalError` subclass whose message says
    what failed and where. Its `transient` says what it costs: a transient error of `read` (a sample
    late or damaged: `HalTimeout`, `HalCorruptFrame`) is one missed sample, counted against the
    miss budget (ufmd.safety); any other HalError, and any HalError of `write`, latches a fault.
    A backend that can tell a sample that came too late from one that never came counts the late
    ones in `late_samples` (the device answered, the host or its link was slow): such misses are
    not held against the budget for lost samples.
    `HalDisconnected` also tells the loop to leave the device alone for the rest of the run.
    Any other exception is a bug, which the loop faults on as well.

    **Real time.** `read`, `write` and `safe` run in the control thread, every cycle: each is
    bounded in time (`read` by its exchange deadline, `write` and `safe` never wait for the
    device) and allocates nothing beyond its result. `from_config`, `open` and `close` are not:
    they may block (a port to open, a handshake to wait for) and run before and after the loop.
    """

    #: The frozen dataclass of this backend's configuration table.
    config_type: ClassVar[type]
    info: HalInfo
    #: Answers that came after their read had timed out, over the backend's life (0 for one that cannot tell).
    late_samples: int = 0

    @classmethod
    def from_config(cls, config: Any, *, period_s: float) -> Self:
        """The backend for its table (a `config_type`) and the loop period, not yet opened."""
        if not isinstance(config, cls.config_type):
            raise TypeError(
                f"{cls.__name__}.from_config: expected a {cls.config_type.__name__}, got {type(config).__name__}"
            )
        return cls(config, period_s)

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire the device; after this, read/write work and the output is at its safe value.
        Raises a HalError that says why not (no answer, the port taken, another device). Blocks."""

    @abc.abstractmethod
    def read(self, cycle_t_s: float) -> Sample:
        """The newest sample. Raises a HalError if no good one can be had before the exchange's
        deadline. Real-time safe.

        `cycle_t_s` is the cycle's nominal time, in seconds on the loop's grid since it started
        (ros2_control's read(time, period); the period is the one given at construction, and a
        skipped cycle shows as a longer step): a backend that models the rig runs it up to
        `cycle_t_s`; one that samples a device on the device's own clock may ignore it. `write`
        is given no time: it applies at once, whatever the backend."""

    @abc.abstractmethod
    def write(self, volts: float) -> None:
        """Apply `volts` to the motor: HalOutOfRange outside info.dac_range_volts (NaN too),
        HalWriteError if the output cannot be applied. Real-time safe: does not wait for the device."""

    @abc.abstractmethod
    def safe(self) -> None:
        """Drive the output to info.safe_volts as far as possible, even unopened or closed. Never
        raises. Real-time safe."""

    @abc.abstractmethod
    def close(self) -> None:
        """Leave the output safe and release the device. Never raises; idempotent."""

    def __enter__(self) -> Hal:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Backend name → (module, class): the `[hal] backend` names the daemon knows.
BACKENDS: Mapping[str, tuple[str, str]] = {
    "sim": ("hal_sim.simhal", "SimHal"),
    "serial": ("drivers.serial_daq", "SerialDaq"),
    "can": ("drivers.can_daq", "CanDaq"),
}


def backend_class(name: str) -> type[Hal]:
    """The backend class registered as `name`, its module imported now."""
    try:
        module_name, class_name = BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown HAL backend {name!r}; known: {', '.join(sorted(BACKENDS))}") from None
    cls = getattr(importlib.import_module(module_name), class_name)
    config_type = getattr(cls, "config_type", None)
    if not (isinstance(cls, type) and issubclass(cls, Hal) and is_dataclass(config_type)):
        raise TypeError(f"HAL backend {name!r}: {module_name}.{class_name} is not a Hal with a dataclass config_type")
    return cls
