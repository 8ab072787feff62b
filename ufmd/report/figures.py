"""PNG figures of recorded runs (matplotlib, through ufmd.plotting), every run in each: hub angle with
its reference, tracking error, motor voltage with the DAC's limits, tip acceleration and its
amplitude spectrum (where the flexible mode shows)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ufmd.plotting import save
from ufmd.report.analysis import RunAnalysis, Trace, amplitude_spectrum

FIGURES = ("angle.png", "error.png", "voltage.png", "accel.png", "accel_spectrum.png")


def write_figures(out: Path, runs: list[RunAnalysis]) -> list[Path]:
    drawers = (_angle, _error, _voltage, _accel, _spectrum)
    return [save(draw(runs), out / name) for draw, name in zip(drawers, FIGURES)]


def _axes(title: str, ylabel: str, xlabel: str = "time since the start (s)") -> tuple[Figure, Axes]:
    figure, axes = plt.subplots(figsize=(9, 4), layout="constrained")
    axes.set(xlabel=xlabel, ylabel=ylabel, title=title)
    axes.grid(alpha=0.3)
    return figure, axes


def _angle(runs: list[RunAnalysis]) -> Figure:
    figure, axes = _axes("Hub angle and reference", "hub angle (rad)")
    axes.plot(runs[0].trace.t_s, runs[0].trace.r_rad, "k--", linewidth=1, label="reference")
    for run in runs:
        axes.plot(run.trace.t_s, run.trace.y_rad, linewidth=1.1, label=run.name)
    axes.legend()
    return figure


def _over_time(runs: list[RunAnalysis], title: str, ylabel: str, signal: Callable[[Trace], np.ndarray]) -> Figure:
    figure, axes = _axes(title, ylabel)
    for run in runs:
        axes.plot(run.trace.t_s, signal(run.trace), linewidth=1, label=run.name)
    axes.legend()
    return figure


def _error(runs: list[RunAnalysis]) -> Figure:
    return _over_time(runs, "Tracking error r - y", "error (rad)", lambda trace: trace.r_rad - trace.y_rad)


def _voltage(runs: list[RunAnalysis]) -> Figure:
    figure, axes = _axes("Motor voltage", "voltage (V)")
    for run in runs:
        axes.plot(run.trace.t_s, run.trace.u_volts, linewidth=1, label=run.name)
    meta = runs[0].run.meta
    limits = (("dac_range_volts", "tab:red", "DAC limits"), ("output_limits_volts", "tab:grey", "[pid] output limits"))
    for key, color, label in limits:
        for volts in meta[key]:
            axes.axhline(volts, color=color, linestyle=":", linewidth=1)
        axes.plot([], [], color=color, linestyle=":", label=label)
    axes.legend()
    return figure


def _accel(runs: list[RunAnalysis]) -> Figure:
    return _over_time(runs, "Tip acceleration", "acceleration (m/s²)", lambda trace: trace.accel_mps2)


def _spectrum(runs: list[RunAnalysis]) -> Figure:
    figure, axes = _axes("Amplitude spectrum of the tip acceleration (Hann window)", "amplitude (m/s²)",
                         xlabel="frequency (Hz)")
    for run in runs:
        frequency, amplitude = amplitude_spectrum(run.trace.accel_mps2, run.trace.period_s)
        axes.semilogy(frequency[1:], amplitude[1:], linewidth=0.8, label=run.name)
    axes.legend()
    return figure
