"""Reference trajectories r(t) for the hub angle, in rad.

Every reference can say where its piecewise-constant segments are, so that overshoot and
steady-state error (ufmd.metrics) are measured per segment with one definition.

The study's bang-bang reference is given only as "±0.3 rad over 21 s". ufmd's default waveform
(`bang_bang`) is: 0 rad until 1 s, +0.3 rad until 8 s, -0.3 rad until 15 s, 0 rad until 21 s: a
positive and a negative excursion of equal size and length, each followed by a return, with 6 s
at the end for the disturbance (see hal_sim.plant) to be rejected.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Segment:
    start_s: float
    end_s: float
    target_rad: float
    step_rad: float  # target minus the previous segment's target (0 for the first)


class Reference(Protocol):
    name: str
    duration_s: float | None  # the waveform's natural length, None if it has none

    def value(self, t_s: float) -> float: ...

    def segments(self, horizon_s: float) -> tuple[Segment, ...]: ...

    def extent(self) -> tuple[float, float]:
        """The lowest and highest value the reference ever takes (for the safety limits)."""
        ...


@dataclass(frozen=True)
class PiecewiseConstant:
    """Holds `initial_rad` until the first switch, then each level from its switch time on."""

    name: str
    switches: tuple[tuple[float, float], ...]  # (time_s, level_rad), increasing in time
    initial_rad: float = 0.0
    duration_s: float | None = None

    def __post_init__(self) -> None:
        times = [t for t, _ in self.switches]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"{self.name}: switch times must increase, got {times}")
        object.__setattr__(self, "_times", tuple(times))
        object.__setattr__(self, "_levels", (self.initial_rad,) + tuple(v for _, v in self.switches))

    def value(self, t_s: float) -> float:
        return self._levels[bisect.bisect_right(self._times, t_s)]  # type: ignore[attr-defined]

    def extent(self) -> tuple[float, float]:
        levels = self._levels  # type: ignore[attr-defined]
        return min(levels), max(levels)

    def segments(self, horizon_s: float) -> tuple[Segment, ...]:
        edges = [0.0] + [t for t in self._times if 0.0 < t < horizon_s] + [horizon_s]  # type: ignore[attr-defined]
        out: list[Segment] = []
        previous = None
        for start, end in zip(edges, edges[1:]):
            target = self.value(start)
            out.append(Segment(start, end, target, 0.0 if previous is None else target - previous))
            previous = target
        return tuple(out)


@dataclass(frozen=True)
class Square:
    """offset ± amplitude, starting high at `start_s`, period `period_s`; offset before."""

    amplitude_rad: float
    period_s: float
    offset_rad: float = 0.0
    start_s: float = 0.0
    name: str = "square"
    duration_s: float | None = None

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError(f"square: period_s = {self.period_s!r}: expected > 0")

    def value(self, t_s: float) -> float:
        if t_s < self.start_s:
            return self.offset_rad
        phase = math.fmod(t_s - self.start_s, self.period_s)
        sign = 1.0 if phase < 0.5 * self.period_s else -1.0
        return self.offset_rad + sign * self.amplitude_rad

    def extent(self) -> tuple[float, float]:
        return _around(self.offset_rad, self.amplitude_rad)

    def segments(self, horizon_s: float) -> tuple[Segment, ...]:
        half = 0.5 * self.period_s
        count = max(0, math.ceil((horizon_s - self.start_s) / half))
        switches = tuple((self.start_s + i * half, self.value(self.start_s + i * half)) for i in range(count))
        return PiecewiseConstant(self.name, switches, self.offset_rad).segments(horizon_s)


@dataclass(frozen=True)
class Sine:
    amplitude_rad: float
    frequency_hz: float
    offset_rad: float = 0.0
    name: str = "sine"
    duration_s: float | None = None

    def value(self, t_s: float) -> float:
        return self.offset_rad + self.amplitude_rad * math.sin(2.0 * math.pi * self.frequency_hz * t_s)

    def extent(self) -> tuple[float, float]:
        return _around(self.offset_rad, self.amplitude_rad)

    def segments(self, horizon_s: float) -> tuple[Segment, ...]:
        return ()


def _around(offset_rad: float, amplitude_rad: float) -> tuple[float, float]:
    return offset_rad - abs(amplitude_rad), offset_rad + abs(amplitude_rad)


def bang_bang(amplitude_rad: float = 0.3) -> PiecewiseConstant:
    """The study's reference: see the module docstring for the waveform."""
    return PiecewiseConstant(
        "bang-bang",
        ((1.0, amplitude_rad), (8.0, -amplitude_rad), (15.0, 0.0)),
        duration_s=21.0,
    )


def step(amplitude_rad: float, at_s: float = 1.0) -> PiecewiseConstant:
    return PiecewiseConstant("step", ((at_s, amplitude_rad),))


def hold(value_rad: float = 0.0) -> PiecewiseConstant:
    return PiecewiseConstant("hold", (), initial_rad=value_rad)


@dataclass(frozen=True)
class Disturbance:
    """The study's disturbance: an exogenous signal added to the plant, shared by the simulated
    rig and the offline tuner so that both see the same one.

    `entry` is where it acts: "input" adds volts to the motor voltage after the DAC (a load
    torque seen through the motor), "output" adds rad to the hub angle. `shape` is "step" (from
    `start_s` on), "pulse" (for `duration_s`) or "none". The study gives only the amplitude,
    0.2608; ufmd's default is a step of 0.2608 V at the motor input at 17 s, in the last,
    level segment of the default bang-bang reference, so its rejection shows in that segment.
    """

    amplitude: float = 0.2608
    entry: str = "input"
    shape: str = "step"
    start_s: float = 17.0
    duration_s: float = 1.0

    def __post_init__(self) -> None:
        if self.entry not in ("input", "output"):
            raise ValueError(f"disturbance entry = {self.entry!r}: expected 'input' or 'output'")
        if self.shape not in ("step", "pulse", "none"):
            raise ValueError(f"disturbance shape = {self.shape!r}: expected 'step', 'pulse' or 'none'")
        if not (math.isfinite(self.amplitude) and math.isfinite(self.start_s)):
            raise ValueError("disturbance amplitude and start_s must be finite")
        if not self.duration_s > 0:
            raise ValueError(f"disturbance duration_s = {self.duration_s!r}: expected > 0")

    def value(self, t_s: float) -> float:
        if self.shape == "none" or t_s < self.start_s:
            return 0.0
        if self.shape == "pulse" and t_s >= self.start_s + self.duration_s:
            return 0.0
        return self.amplitude

    def input_volts(self, t_s: float) -> float:
        return self.value(t_s) if self.entry == "input" else 0.0

    def output_rad(self, t_s: float) -> float:
        return self.value(t_s) if self.entry == "output" else 0.0


NO_DISTURBANCE = Disturbance(shape="none")


MAX_TIME_S = 86_400.0  # a day: the latest start and the longest period a reference may have
MAX_FREQUENCY_HZ = 100.0  # far above the hub's bandwidth


@dataclass(frozen=True)
class ReferenceConfig:
    """The [reference] table: which waveform and its parameters."""

    KINDS = ("bang-bang", "step", "square", "sine", "hold")

    kind: str = "bang-bang"
    amplitude_rad: float = 0.3
    start_s: float = 1.0  # step, square
    period_s: float = 14.0  # square
    frequency_hz: float = 0.1  # sine
    offset_rad: float = 0.0  # square, sine, hold

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"kind = {self.kind!r}: expected one of {', '.join(self.KINDS)}")
        # Bounds far beyond any experiment on the rig, so that no request can overflow the law.
        if not 0.0 <= self.start_s <= MAX_TIME_S:
            raise ValueError(f"start_s = {self.start_s!r}: expected 0 .. {MAX_TIME_S:g} s")
        if not 0.0 < self.period_s <= MAX_TIME_S:
            raise ValueError(f"period_s = {self.period_s!r}: expected > 0 and <= {MAX_TIME_S:g} s")
        if not 0.0 < self.frequency_hz <= MAX_FREQUENCY_HZ:
            raise ValueError(f"frequency_hz = {self.frequency_hz!r}: expected > 0 and <= {MAX_FREQUENCY_HZ:g} Hz")

    def build(self) -> Reference:
        if self.kind == "bang-bang":
            return bang_bang(self.amplitude_rad)
        if self.kind == "step":
            return step(self.amplitude_rad, self.start_s)
        if self.kind == "square":
            return Square(self.amplitude_rad, self.period_s, self.offset_rad, self.start_s)
        if self.kind == "sine":
            return Sine(self.amplitude_rad, self.frequency_hz, self.offset_rad)
        return hold(self.offset_rad)


def prbs(samples: int, amplitude_volts: float = 1.0, hold_samples: int = 10, seed: int | None = 0) -> np.ndarray:
    """An identification input: a seeded random binary sequence of ±amplitude.

    Each level is held for `hold_samples` samples, which puts the excitation's power below
    about 1/(2 hold) of the sampling rate, where a slow plant (the hub) responds. Not an LFSR
    maximum-length sequence: a seed makes any length reproducible.
    """
    if samples < 0 or hold_samples < 1:
        raise ValueError(f"prbs: samples = {samples}, hold_samples = {hold_samples}: expected >= 0 and >= 1")
    levels = np.random.default_rng(seed).choice((-amplitude_volts, amplitude_volts), size=-(-samples // hold_samples))
    return np.repeat(levels, hold_samples)[:samples]
