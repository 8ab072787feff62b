"""What a recorded run says about its controller: the tracking metrics of its last stretch of
RUNNING (ufmd.metrics, the definitions the daemon's summary and the tuner use), per pulse of a
piecewise-constant reference, and the warnings a reader of its numbers needs: gains on the
tuning box's bounds, an output at the DAC's limit, samples lost, faults, misses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufmd import metrics
from ufmd.pid import GainBounds, PidGains
from ufmd.run_files import Run, RunError
from ufmd.safety import State

#: A reference that changes more often than this in a run is not piecewise constant (a sine, a
#: chirp): it gets its MSE, and no overshoot or steady-state error per pulse.
MAX_SEGMENTS = 64
#: A gain within this fraction of its range from a bound of the box sits on that bound.
BOUND_FRACTION = 1e-3
#: How close to the DAC's limit (V) an output counts as at it (far below one DAC step).
AT_LIMIT_VOLTS = 1e-6


@dataclass(frozen=True)
class Trace:
    """The cycles measured: the last stretch of RUNNING, without the cycles that had no sample;
    time from the start of the stretch."""

    t_s: np.ndarray
    r_rad: np.ndarray
    y_rad: np.ndarray
    u_volts: np.ndarray
    accel_mps2: np.ndarray
    period_s: float


@dataclass(frozen=True)
class RunAnalysis:
    run: Run
    name: str
    gains: PidGains
    trace: Trace
    summary: metrics.TrackingSummary
    per_pulse: bool  # False: the reference is not piecewise constant
    warnings: tuple[str, ...]


def analyse(run: Run, bounds: GainBounds) -> RunAnalysis:
    """The run's metrics and warnings; `bounds`, the box the gains were searched in."""
    columns = run.columns()
    meta = run.meta
    stretch = metrics.last_running_stretch(columns["state"] == State.RUNNING)
    kept = stretch & (columns["missed"] == 0)
    if np.count_nonzero(kept) < 2:
        raise RunError(f"run {run.run_id}: fewer than 2 cycles RUNNING with a sample: nothing to report "
                       "(was the loop started while it recorded?)")
    t = columns["t_s"][kept]
    trace = Trace(t - t[0], columns["r_rad"][kept], columns["y_rad"][kept], columns["u_volts"][kept],
                  columns["accel_mps2"][kept], float(meta["ts_s"]))
    segments = metrics.recorded_segments(trace.t_s, trace.r_rad, trace.period_s)
    per_pulse = len(segments) <= MAX_SEGMENTS
    summary = metrics.tracking_summary(trace.t_s, trace.r_rad, trace.y_rad, segments if per_pulse else ())
    gains, gains_note = _gains(run, columns["gains_revision"][stretch])
    warnings = [w for w in (gains_note, _lost(meta), _faults(meta), _misses(stretch, kept, trace.period_s)) if w]
    if not per_pulse:
        warnings.append(f"the reference ({meta.get('reference', '?')}) changes {len(segments) - 1} times: not "
                        "piecewise constant, so no overshoot or steady-state error per pulse, the MSE only")
    warnings += bound_warnings(gains, bounds)
    warnings += saturation_warnings(trace.u_volts, columns["saturated"][kept], meta, trace.period_s)
    label = meta.get("label")
    name = f"{run.run_id} ({label})" if label else run.run_id
    return RunAnalysis(run, name, gains, trace, summary, per_pulse, tuple(f"{run.run_id}: {w}" for w in warnings))


def _gains(run: Run, revisions: np.ndarray) -> tuple[PidGains, str]:
    """The gains of the stretch: those at the run's start or its end, by the revision the
    cycles name; a note when they changed within it."""
    meta = run.meta
    known = {meta["gains_revision"]: meta["gains"]}
    at_end = meta.get("at_end", {})
    if "gains" in at_end:
        known[at_end.get("gains_revision", meta["gains_revision"])] = at_end["gains"]
    used = [int(r) for r in np.unique(revisions)]
    chosen = known.get(used[-1], meta["gains"])
    note = "" if len(used) == 1 else (f"the gains changed while it ran (revisions {', '.join(map(str, used))}): "
                                      f"the table names the last, Kp={chosen['kp']:g} Ki={chosen['ki']:g} "
                                      f"Kd={chosen['kd']:g}")
    return PidGains(chosen["kp"], chosen["ki"], chosen["kd"]), note


def _lost(meta: dict) -> str:
    lost = meta.get("lost", 0)
    return f"{lost} samples lost in the recording: the metrics are over those kept" if lost else ""


def _faults(meta: dict) -> str:
    faults = meta.get("faults", 0)
    return f"the loop went into FAULT {faults} time(s) while it recorded" if faults else ""


def _misses(stretch: np.ndarray, kept: np.ndarray, period_s: float) -> str:
    missed = int(np.count_nonzero(stretch & ~kept))
    return f"{missed} cycles without a sample ({missed * period_s:g} s) left out of the metrics" if missed else ""


def bound_warnings(gains: PidGains, bounds: GainBounds) -> list[str]:
    """A warning for each gain on a bound of the box it was tuned in: a search that ends there
    was stopped by the box, not by its objective."""
    out = []
    for name, label in (("kp", "Kp"), ("ki", "Ki"), ("kd", "Kd")):
        lo, hi = getattr(bounds, name)
        value = getattr(gains, name)
        margin = BOUND_FRACTION * (hi - lo)
        side = "lower" if value <= lo + margin else "upper" if value >= hi - margin else ""
        if side:
            out.append(f"{label} = {value:g} sits on the {side} bound of ufmd tune's search box [{lo:g}, {hi:g}]: "
                       f"the search was stopped by the box, not by its objective (widen --{name}-range, and "
                       "[gain_bounds] on the rig, to see where it would go)")
    return out


def saturation_warnings(u_volts: np.ndarray, clipped: np.ndarray, meta: dict, period_s: float) -> list[str]:
    """Where the output sat at the DAC's limit, and where the PID's output was clipped to
    narrower `[pid]` limits: there the response is the limit's, not the controller's."""
    out = []
    dac_lo, dac_hi = meta["dac_range_volts"]
    at_limit = (u_volts <= dac_lo + AT_LIMIT_VOLTS) | (u_volts >= dac_hi - AT_LIMIT_VOLTS)
    if np.any(at_limit):
        out.append(f"the output is at the DAC limit ([{dac_lo:g}, {dac_hi:g}] V) in {_share(at_limit, period_s)}: "
                   "the controller saturates")
    pid_lo, pid_hi = meta["output_limits_volts"]
    clipped_inside = (np.asarray(clipped) != 0) & ~at_limit
    if (pid_lo, pid_hi) != (dac_lo, dac_hi) and np.any(clipped_inside):
        out.append(f"the PID's output is clipped to the [pid] limits [{pid_lo:g}, {pid_hi:g}] V in "
                   f"{_share(clipped_inside, period_s)}")
    return out


def _share(mask: np.ndarray, period_s: float) -> str:
    """`N of M cycles (x %), the longest stretch y s`."""
    count = int(np.count_nonzero(mask))
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    longest = int(np.max(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)))
    return (f"{count} of {len(mask)} cycles ({100.0 * count / len(mask):.1f} %), the longest stretch "
            f"{longest * period_s:.3g} s")


def amplitude_spectrum(x: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The single-sided amplitude spectrum of `x` (its mean removed, a Hann window, scaled so
    that a sine of amplitude A shows A): frequencies in Hz and amplitudes in x's unit."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)] - np.mean(x[np.isfinite(x)])
    window = np.hanning(len(x))
    amplitude = 2.0 * np.abs(np.fft.rfft(x * window)) / max(np.sum(window), 1e-300)
    return np.fft.rfftfreq(len(x), period_s), amplitude
