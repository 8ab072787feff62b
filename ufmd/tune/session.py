"""One tuning on a model, written to a folder: what `ufmd tune` does and `ufmd demo` reuses.

The search runs with a progress callback; the tuned gains are then compared with the baseline
and the study's FPA gains in one batched closed loop, and the folder gets gains.toml,
summary.md/.json and the figures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ufmd.arx import ArxModel
from ufmd.optimize.problem import CostFunction, SearchOptions
from ufmd.pid import PAPER_FPA_GAINS, PidConfig, PidGains
from ufmd.progress import Progress
from ufmd.reference import ReferenceConfig
from ufmd.tune.closed_loop import Rig, Scenario
from ufmd.tune.report import GainSetRow, compare, write_gains_file, write_summary
from ufmd.tune.tuner import TuneResult, TuneSettings, population_cost, tune


@dataclass(frozen=True)
class Tuning:
    result: TuneResult
    rows: list[GainSetRow]  # the baseline first, then the study's FPA gains, then the tuned ones
    header: str
    criterion: str


def tune_and_write(folder: Path, model: ArxModel, model_name: str, settings: TuneSettings, baseline: PidGains,
                   duration_s: float, period_s: float, progress: Progress) -> Tuning:
    rig = Rig.like_sim(model)
    scenario = Scenario(ReferenceConfig().build(), duration_s, PidConfig(), period_s)
    options = settings.fpa if settings.method == "fpa" else settings.csa
    started = time.perf_counter()
    result = tune(rig, scenario, settings, _with_progress(population_cost(rig, scenario, settings.objective),
                                                          options, progress))
    elapsed = time.perf_counter() - started
    gain_sets = {"heuristic": baseline, "paper FPA": PAPER_FPA_GAINS, f"tuned {settings.method.upper()}": result.gains}
    criterion = settings.objective.criterion
    rows, run = compare(rig, scenario, settings.objective, gain_sets)
    header = (
        f"# PID tuning on {model_name} ({settings.method.upper()}, seed {settings.seed})\n\n"
        f"{criterion.upper()} over {duration_s:g} s of the bang-bang reference at "
        f"{period_s * 1e3:g} ms; {result.evaluations} evaluations in {elapsed:.2f} s. The first row is the baseline."
    )
    write_gains_file(folder / "gains.toml", result.gains,
                     f"tuned by ufmd tune --method {settings.method} --seed {settings.seed} on {model_name}")
    write_summary(folder, result, rows, header, criterion)
    from ufmd.tune.figures import write_figures  # here: matplotlib once the numbers are in

    write_figures(folder, run, list(gain_sets), result)
    return Tuning(result, rows, header, criterion)


def _with_progress(cost: CostFunction, options: SearchOptions, progress: Progress) -> CostFunction:
    """`cost`, reporting the evaluations done of the search's budget and the best cost so far."""
    per_generation = getattr(options, "evaluations_per_generation", options.population)
    total = options.population + per_generation * options.generations
    done, best = 0, float("inf")

    def counted(population: np.ndarray) -> np.ndarray:
        nonlocal done, best
        costs = cost(population)
        done += len(population)
        finite = costs[np.isfinite(costs)]
        best = min(best, float(finite.min())) if finite.size else best
        progress(min(done, total), total, f"best {best:.4g}")
        return costs

    return counted
