"""PNG figures of a sweep (matplotlib, through ufmd.plotting).

For the best model of each method: measured vs predicted output (one-step and free-run) on
the validation data with the split marked, the one-step error, the residual correlations with
their confidence bands, and the pole-zero map with the unit circle and the near-unit radius.
For each search: the convergence curves of every order, as best cost / least-squares MSE
against evaluations, so that 1 is the exact optimum. Axes carry the signals' names and units as
the record gives them. Which figures there are, and the processes that draw them:
ufmd.ident.figure_workers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import LogLocator, NullLocator

from ufmd.ident.estimate import METHOD_NAMES
from ufmd.ident.figure_workers import Job
from ufmd.ident.sweep import SweepResult, SweepRow
from ufmd.ident.validation import Outputs, fit_text
from ufmd.plotting import save


def draw(result: SweepResult, out: Path, jobs: list[Job]) -> list[Path]:
    return [save(figure(result, job), out / job.name) for job in jobs]


def figure(result: SweepResult, job: Job) -> Figure:
    """One figure of ufmd.ident.figure_workers' list, not yet saved."""
    if job.row is None or job.outputs is None:
        return _SWEEP_DRAWERS[job.kind](result)
    return _MODEL_DRAWERS[job.kind](result, job.row, job.outputs)


def _figure(size: tuple[float, float], rows: int = 1, columns: int = 1, left: float = 0.1, bottom: float = 0.13,
            **layout: object) -> tuple[Figure, object]:
    """Axes in fixed margins: a layout engine measures every tick label twice, which costs
    more than the drawing itself."""
    squeeze = bool(layout.pop("squeeze", True))
    return plt.subplots(rows, columns, figsize=size, squeeze=squeeze,
                        gridspec_kw={"left": left, "right": 0.97, "bottom": bottom, "top": 0.9, **layout})


def _few_ticks(axes: plt.Axes) -> None:
    """A log axis of many decades with a few labelled ticks and no minor ones: each tick is
    objects to make, and a text to measure and draw."""
    axes.yaxis.set_major_locator(LogLocator(numticks=8))
    axes.yaxis.set_minor_locator(NullLocator())


def _title(row: SweepRow) -> str:
    return f"{METHOD_NAMES[row.method]} {row.structure.label}"


def _time(result: SweepResult) -> np.ndarray:
    record = result.phases.shown
    return np.arange(record.samples) * record.ts_s


def _mark_split(axes: plt.Axes, result: SweepResult) -> None:
    if result.phases.validation is not None:
        return
    at_s = result.split * result.record.ts_s
    axes.axvline(at_s, color="k", linestyle="--", linewidth=1)
    axes.text(at_s, 1.0, " validation ", transform=axes.get_xaxis_transform(), va="top")


def _where(result: SweepResult) -> str:
    shown = result.phases.validation
    return f"validation record {Path(shown.source).name}" if shown is not None else "estimation | validation"


def _fit(result: SweepResult, row: SweepRow, found: Outputs) -> Figure:
    t, v, record = _time(result), row.validation, result.phases.shown
    figure, axes = _figure((9, 4))
    axes.plot(t, record.y, color="k", linewidth=1, label="measured")
    axes.plot(t[found.start :], found.one_step[found.start :], linewidth=1, label=f"one-step ({fit_text(v.one_step_fit_percent)} %)")
    bounded = np.abs(found.free_run) < 1e3 * (np.nanmax(np.abs(record.y)) + 1.0)
    axes.plot(t, np.where(bounded, found.free_run, np.nan), linewidth=1, label=f"free-run ({fit_text(v.free_run_fit_percent)} %)")
    _mark_split(axes, result)
    axes.set(xlabel="time [s]", ylabel=record.output_axis, title=f"{_title(row)}: measured and predicted output ({_where(result)})")
    axes.legend(loc="lower left")
    return figure


def _error(result: SweepResult, row: SweepRow, found: Outputs) -> Figure:
    t, v, record = _time(result), row.validation, result.phases.shown
    figure, axes = _figure((9, 3), bottom=0.17)
    axes.plot(t[found.start :], record.y[found.start :] - found.one_step[found.start :], linewidth=1)
    _mark_split(axes, result)
    unit = f" [{record.output_unit}]" if record.output_unit else ""
    axes.set(xlabel="time [s]", ylabel=f"one-step error{unit}",
             title=f"{_title(row)}: modelling MSE {v.modelling_mse:.3e}, validation MSE {v.validation_mse:.3e}")
    return figure


def _residuals(result: SweepResult, row: SweepRow, found: Outputs) -> Figure:
    c = row.validation.correlation
    figure, (auto, cross) = _figure((8, 6), rows=2, bottom=0.09, hspace=0.3)
    for axes, lags, values, name in ((auto, c.auto_lags, c.auto, "autocorrelation of e"),
                                     (cross, c.cross_lags, c.cross, "cross-correlation of u and e")):
        axes.vlines(lags, 0.0, values, linewidth=1.5)
        axes.plot(lags, values, "o", markersize=3, color="tab:blue")
        axes.axhline(0.0, color="grey", linewidth=0.5)
        axes.axhspan(-c.band, c.band, color="tab:blue", alpha=0.15, label=f"{100 * c.level:g} % band")
        axes.set(xlabel="lag [samples]", ylabel=name)
        axes.legend(loc="upper right")
    auto.set_title(f"{_title(row)}: residuals {c.verdict} (validation)")
    return figure


def _poles(result: SweepResult, row: SweepRow, found: Outputs) -> Figure:
    v = row.validation
    figure, axes = _figure((5, 5), left=0.16, bottom=0.1)
    angle = np.linspace(0.0, 2.0 * np.pi, 400)
    axes.plot(np.cos(angle), np.sin(angle), color="k", linewidth=1)
    radius = v.near_unit_radius
    axes.plot(radius * np.cos(angle), radius * np.sin(angle), color="tab:red", linewidth=0.8, linestyle=":",
              label=f"near-unit |z| = {radius:g}")
    axes.plot(v.poles.real, v.poles.imag, "x", markersize=9, label="poles")
    if len(v.zeros):
        axes.plot(v.zeros.real, v.zeros.imag, "o", fillstyle="none", markersize=8, label="zeros")
    axes.set_aspect("equal")
    axes.axhline(0.0, color="grey", linewidth=0.5)
    axes.axvline(0.0, color="grey", linewidth=0.5)
    axes.set(xlabel="Re z", ylabel="Im z", title=f"{_title(row)}: {v.stability}, max |p| = {v.max_pole_magnitude:.4f}")
    axes.legend(loc="lower left", fontsize="small")
    return figure


def _convergence(result: SweepResult) -> Figure:
    methods = [m for m in result.options.methods if m != "ls"]
    figure, axes_list = _figure((6 * len(methods), 4), columns=len(methods), squeeze=False, wspace=0.3)
    for axes, method in zip(axes_list[0], methods):
        for row in result.rows_of(method):
            search = row.estimate.search
            if search is None or row.estimate.least_squares_mse <= 0:
                continue
            evaluations = np.cumsum(search.evaluations_per_generation)
            axes.semilogy(evaluations, search.best_cost_per_generation / row.estimate.least_squares_mse, label=row.structure.label)
        axes.axhline(1.0, color="k", linestyle="--", linewidth=1)
        _few_ticks(axes)
        axes.set(xlabel="evaluations", ylabel="best MSE / least-squares MSE", title=f"{METHOD_NAMES[method]}: convergence")
        axes.legend(loc="upper right", fontsize="small", ncol=2)
    return figure


def _mse_by_order(result: SweepResult) -> Figure:
    figure, axes = _figure((7, 4), left=0.14)
    unit = result.phases.shown.output_unit
    for method in result.options.methods:
        rows = result.rows_of(method)
        orders = [r.order for r in rows]
        axes.semilogy(orders, [r.validation.validation_mse for r in rows], "o-", label=f"{method} validation")
        unstable = [r for r in rows if not r.validation.stable]
        axes.semilogy([r.order for r in unstable], [r.validation.validation_mse for r in unstable], "rx", markersize=10)
    axes.plot([], [], "rx", label="unstable")
    _few_ticks(axes)
    axes.set(xlabel="order", ylabel=f"one-step validation MSE{f' [{unit}²]' if unit else ''}", title="validation MSE by order")
    axes.legend(loc="upper left")
    return figure


_MODEL_DRAWERS: dict[str, Callable[[SweepResult, SweepRow, Outputs], Figure]] = {
    "fit": _fit, "error": _error, "residuals": _residuals, "poles": _poles,
}
_SWEEP_DRAWERS: dict[str, Callable[[SweepResult], Figure]] = {"convergence": _convergence, "mse_by_order": _mse_by_order}
