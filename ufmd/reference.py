"""Reference trajectories r(t) for the hub angle, in rad.

Every reference can say where its piecewise-constant segments are, so that overshoot and
steady-state error (ufmd.metrics) are measured per segment with one definition.

The study's bang-bang reference is given only as "±0.3 rad over 21 s". ufmd's default waveform
(`bang_bang`) is: 0 rad until 1 s, +0.3 rad until 8 s, -0.3 rad until 15 s, 0 rad until 21 s: a
positive and a negative excursion of equal size and length, each followed by a return, with 6 s
at the end for the disturbance (see hal_sim.plant) to be rejected.

The inputs of identification experiments (`ExperimentConfig`: PRBS, multisine, chirp, voltage
steps) are here too, in volts: what the loop plays instead of, or on top of, the PID's output
(ufmd.excitation).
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


def prbs(
    samples: int, amplitude_volts: float = 1.0, hold_samples: int = 10, seed: int | None = 0, inverse_repeat: int = 0,
) -> np.ndarray:
    """An identification input: a seeded random binary sequence of ±amplitude.

    Each level is held for `hold_samples` samples (its clock period), which puts the
    excitation's power below about 1/(2 hold) of the sampling rate, where a slow plant (the hub)
    responds. Not an LFSR maximum-length sequence: a seed makes any length reproducible.

    `inverse_repeat` > 0 makes it an inverse-repeat sequence: that many random levels, then the
    same with the sign reversed, over and over. Its running sum comes back to zero every
    2 x inverse_repeat levels, so that an open-loop plant close to an integrator (the hub) comes
    back too instead of drifting away as it would on a random walk; the price is no power below
    the repeat's frequency (its spectrum holds the odd harmonics of 1/(2 inverse_repeat) clocks).
    """
    if samples < 0 or hold_samples < 1 or inverse_repeat < 0:
        raise ValueError(f"prbs: samples = {samples}, hold_samples = {hold_samples}, inverse_repeat = "
                         f"{inverse_repeat}: expected >= 0, >= 1 and >= 0")
    count = -(-samples // hold_samples)
    rng = np.random.default_rng(seed)
    if inverse_repeat:
        drawn = rng.choice((-amplitude_volts, amplitude_volts), size=inverse_repeat)
        levels = np.resize(np.concatenate((drawn, -drawn)), count)
    else:
        levels = rng.choice((-amplitude_volts, amplitude_volts), size=count)
    return np.repeat(levels, hold_samples)[:samples]


def steps(samples: int, amplitude_volts: float, hold_samples: int) -> np.ndarray:
    """Bang-bang voltage steps: +amplitude for `hold_samples`, then -amplitude as long, and so on
    (zero mean over each pair, so that a near-integrator comes back)."""
    if samples < 0 or hold_samples < 1:
        raise ValueError(f"steps: samples = {samples}, hold_samples = {hold_samples}: expected >= 0 and >= 1")
    level = (np.arange(samples) // hold_samples) % 2
    return np.where(level == 0, amplitude_volts, -amplitude_volts)


def multisine(samples: int, amplitude_volts: float, period_s: float, low_hz: float, high_hz: float) -> np.ndarray:
    """The harmonics of `low_hz` up to `high_hz`, of equal amplitude, with Schroeder's phases (a
    low crest factor: much power for its peak), scaled to a peak of `amplitude_volts`. Periodic:
    one period of 1/low_hz (in whole samples) is computed by an inverse FFT, then repeated."""
    period_samples = round(1.0 / (low_hz * period_s))
    harmonics = np.arange(1, math.floor(high_hz / low_hz + 1e-9) + 1)
    if period_samples < 2 * harmonics[-1] + 1:
        raise ValueError(f"multisine: high_hz = {high_hz:g} Hz is not below the Nyquist frequency "
                         f"{0.5 / period_s:g} Hz of the period {period_s:g} s")
    spectrum = np.zeros(period_samples // 2 + 1, dtype=complex)
    spectrum[harmonics] = np.exp(-1j * np.pi * harmonics * (harmonics - 1) / len(harmonics))
    one_period = np.fft.irfft(spectrum, period_samples)
    one_period *= amplitude_volts / np.max(np.abs(one_period))
    return np.resize(one_period, samples)


def chirp(samples: int, amplitude_volts: float, period_s: float, low_hz: float, high_hz: float) -> np.ndarray:
    """A sine of `amplitude_volts` whose frequency sweeps linearly from `low_hz` to `high_hz`
    over the `samples`."""
    if not high_hz < 0.5 / period_s:
        raise ValueError(f"chirp: high_hz = {high_hz:g} Hz is not below the Nyquist frequency "
                         f"{0.5 / period_s:g} Hz of the period {period_s:g} s")
    t_s = np.arange(samples) * period_s
    length_s = max(samples * period_s, period_s)
    return amplitude_volts * np.sin(2.0 * np.pi * (low_hz * t_s + 0.5 * (high_hz - low_hz) * t_s**2 / length_s))


#: The longest excitation an experiment may have, in samples (8 MiB of float64): 2.9 h at 100 Hz,
#: 17 min at 1 kHz. The whole sequence is computed when it is asked for, so that the loop only
#: indexes it.
MAX_EXPERIMENT_SAMPLES = 1 << 20


@dataclass(frozen=True)
class ExperimentConfig:
    """The [experiment] table, and the fields of `ufmd cmd experiment`: an excitation for
    identification, in volts, for `duration_s`.

    `loop = "open"`: the motor voltage is the excitation, the PID out of the loop (the data an
    ARX model should be identified from); `"closed"`: the excitation is added to the PID's
    output while it tracks the reference. `clock_period_s` is the PRBS's clock (each level's
    least length) and each level's length for `steps`; `seed` draws the PRBS's levels, and
    `inverse_repeat_clocks` > 0 repeats them with the sign reversed after that many clocks (see
    `prbs`: an open-loop near-integrator then comes back); `low_hz` .. `high_hz` is the band of
    `multisine` (harmonics of low_hz) and the sweep of `chirp`.
    """

    KINDS = ("none", "prbs", "multisine", "chirp", "steps")
    LOOPS = ("open", "closed")

    kind: str = "none"
    loop: str = "open"
    amplitude_volts: float = 0.5
    duration_s: float = 60.0
    clock_period_s: float = 0.05
    low_hz: float = 0.1
    high_hz: float = 5.0
    seed: int = 0
    inverse_repeat_clocks: int = 0

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"kind = {self.kind!r}: expected one of {', '.join(self.KINDS)}")
        if self.loop not in self.LOOPS:
            raise ValueError(f"loop = {self.loop!r}: expected one of {', '.join(self.LOOPS)}")
        if not 0.0 < self.amplitude_volts < math.inf:
            raise ValueError(f"amplitude_volts = {self.amplitude_volts!r}: expected > 0")
        for name in ("duration_s", "clock_period_s"):
            if not 0.0 < getattr(self, name) <= MAX_TIME_S:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected > 0 and <= {MAX_TIME_S:g} s")
        if self.seed < 0:
            raise ValueError(f"seed = {self.seed!r}: expected >= 0")
        if not 0 <= self.inverse_repeat_clocks <= MAX_EXPERIMENT_SAMPLES:
            raise ValueError(f"inverse_repeat_clocks = {self.inverse_repeat_clocks!r}: expected 0 .. "
                             f"{MAX_EXPERIMENT_SAMPLES}")
        if not 0.0 < self.low_hz < self.high_hz <= MAX_FREQUENCY_HZ:
            raise ValueError(f"low_hz = {self.low_hz!r}, high_hz = {self.high_hz!r}: expected "
                             f"0 < low_hz < high_hz <= {MAX_FREQUENCY_HZ:g} Hz")

    def extent(self) -> tuple[float, float]:
        """The lowest and highest volts the excitation takes: every kind stays within ±amplitude."""
        return _around(0.0, self.amplitude_volts)

    def describe(self) -> str:
        repeat = f", inverse repeat every {self.inverse_repeat_clocks} clocks" if self.inverse_repeat_clocks else ""
        shape = {
            "prbs": f", clock {self.clock_period_s:g} s, seed {self.seed}{repeat}",
            "steps": f", each {self.clock_period_s:g} s",
            "multisine": f", {self.low_hz:g}-{self.high_hz:g} Hz",
            "chirp": f", {self.low_hz:g}-{self.high_hz:g} Hz",
        }.get(self.kind, "")
        return f"{self.kind} ±{self.amplitude_volts:g} V{shape}, {self.duration_s:g} s, {self.loop} loop"

    def samples(self, period_s: float) -> int:
        """The excitation's length in cycles of `period_s`."""
        samples = round(self.duration_s / period_s)
        if not 1 <= samples <= MAX_EXPERIMENT_SAMPLES:
            raise ValueError(f"duration_s = {self.duration_s:g} s is {samples} cycles of {period_s:g} s: "
                             f"expected 1 .. {MAX_EXPERIMENT_SAMPLES}")
        return samples

    def clock_samples(self, period_s: float) -> int:
        """`clock_period_s` in cycles of `period_s`: a whole number of them, or ValueError."""
        cycles = self.clock_period_s / period_s
        if round(cycles) < 1 or not math.isclose(cycles, round(cycles), rel_tol=1e-9, abs_tol=1e-6):
            raise ValueError(f"clock_period_s = {self.clock_period_s:g} s is not a whole number of loop "
                             f"periods ({period_s:g} s)")
        return round(cycles)

    def volts(self, period_s: float) -> np.ndarray:
        """The whole excitation, one value per cycle of `period_s` (ValueError if it cannot be
        made at that period); empty for kind "none"."""
        if self.kind == "none":
            return np.zeros(0)
        n, amplitude = self.samples(period_s), self.amplitude_volts
        if self.kind == "prbs":
            return prbs(n, amplitude, self.clock_samples(period_s), self.seed, self.inverse_repeat_clocks)
        if self.kind == "steps":
            return steps(n, amplitude, self.clock_samples(period_s))
        if self.kind == "multisine":
            return multisine(n, amplitude, period_s, self.low_hz, self.high_hz)
        return chirp(n, amplitude, period_s, self.low_hz, self.high_hz)
