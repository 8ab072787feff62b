"""PNG figures of a tuning (matplotlib, through ufmd.plotting): the responses of each gain set with the
reference, their control voltage, the convergence of the objective (the study's Fig. 35.10) and
of each gain (Fig. 35.11)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from ufmd.plotting import save
from ufmd.tune.closed_loop import ClosedLoopRun
from ufmd.tune.tuner import TuneResult


def write_figures(out: Path, run: ClosedLoopRun, names: list[str], result: TuneResult) -> list[Path]:
    return [
        save(_responses(run, names), out / "responses.png"),
        save(_voltage(run, names), out / "voltage.png"),
        save(_convergence(result), out / "convergence.png"),
        save(_gains(result), out / "gains_convergence.png"),
    ]


def _responses(run: ClosedLoopRun, names: list[str]) -> Figure:
    figure, axes = plt.subplots(figsize=(9, 4.5), layout="constrained")
    axes.plot(run.t_s, run.r_rad, "k--", linewidth=1, label="reference")
    for name, y in zip(names, run.y_rad):
        axes.plot(run.t_s, y, linewidth=1.2, label=name)
    axes.set(xlabel="time (s)", ylabel="hub angle (rad)", title="Closed-loop responses on the model")
    axes.grid(alpha=0.3)
    axes.legend()
    return figure


def _voltage(run: ClosedLoopRun, names: list[str]) -> Figure:
    figure, axes = plt.subplots(figsize=(9, 4), layout="constrained")
    for name, u in zip(names, run.u_volts):
        axes.plot(run.t_s, u, linewidth=1, label=name)
    axes.set(xlabel="time (s)", ylabel="motor voltage (V)", title="Control voltage")
    axes.grid(alpha=0.3)
    axes.legend()
    return figure


def _convergence(result: TuneResult) -> Figure:
    figure, axes = plt.subplots(figsize=(7, 4), layout="constrained")
    axes.plot(np.arange(len(result.best_cost_per_generation)), result.best_cost_per_generation)
    axes.set(xlabel="generation", ylabel="best objective", yscale="log",
             title=f"{result.method.upper()} convergence of the objective")
    axes.grid(alpha=0.3, which="both")
    return figure


def _gains(result: TuneResult) -> Figure:
    figure, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True, layout="constrained")
    generations = np.arange(len(result.best_gains_per_generation))
    for i, (ax, name) in enumerate(zip(axes, ("Kp", "Ki", "Kd"))):
        ax.plot(generations, result.best_gains_per_generation[:, i])
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{result.method.upper()} convergence of the gains")
    axes[-1].set_xlabel("generation")
    return figure
