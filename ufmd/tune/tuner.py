"""PID tuning on a model: FPA or CSA over the gain box, against a heuristic baseline.

The study tunes with FPA at N = 10 flowers, G = 150 generations, alpha = 0.01, p = 0.8 (and CSA
with the same budget); those are the defaults here. The searches are ufmd.optimize's, the very
ones identification uses; this module only says what a candidate costs: a closed-loop run of
ufmd.tune.closed_loop scored by ufmd.tune.objective.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ufmd.optimize import cuckoo, flower
from ufmd.optimize.problem import CostFunction
from ufmd.pid import GainBounds, PidGains
from ufmd.tune.closed_loop import Rig, Scenario, simulate
from ufmd.tune.objective import Objective

Method = Literal["fpa", "csa"]
METHODS: tuple[Method, ...] = ("fpa", "csa")

#: The search box: the gains the daemon accepts by default ([gain_bounds]), so that what is
#: tuned can be pushed as it is; a wider box needs a wider [gain_bounds] on the rig too.
DEFAULT_TUNING_BOUNDS = GainBounds()
PAPER_FPA_TUNING = flower.FlowerOptions(population=10, generations=150, alpha=0.01, p=0.8)
PAPER_CSA_TUNING = cuckoo.CuckooOptions(population=10, generations=150, alpha=0.01, pa=0.25)


@dataclass(frozen=True)
class TuneSettings:
    method: Method = "fpa"
    objective: Objective = field(default_factory=Objective)
    bounds: GainBounds = DEFAULT_TUNING_BOUNDS
    fpa: flower.FlowerOptions = PAPER_FPA_TUNING
    csa: cuckoo.CuckooOptions = PAPER_CSA_TUNING
    seed: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method = {self.method!r}: expected one of {', '.join(METHODS)}")


@dataclass(frozen=True)
class TuneResult:
    method: Method
    gains: PidGains
    cost: float
    best_cost_per_generation: np.ndarray  # (G + 1,): index 0 is the initial population
    best_gains_per_generation: np.ndarray  # (G + 1, 3): kp, ki, kd
    evaluations: int
    seed: int


class _BestSoFar:
    """Remembers the best candidate after every population evaluation, by evaluation count."""

    def __init__(self) -> None:
        self.best_cost = np.inf
        self.best_x = np.full(3, np.nan)
        self.evaluations = 0
        self.snapshots: dict[int, np.ndarray] = {}

    def update(self, population: np.ndarray, cost: np.ndarray) -> None:
        self.evaluations += len(cost)
        i = int(np.argmin(cost))
        if cost[i] <= self.best_cost:
            self.best_cost, self.best_x = float(cost[i]), population[i].copy()
        self.snapshots[self.evaluations] = self.best_x.copy()


def population_cost(rig: Rig, scenario: Scenario, objective: Objective):
    """The cost of a population of (kp, ki, kd) rows: one batched closed-loop run."""
    segments = scenario.reference.segments(scenario.duration_s)
    limits = (scenario.pid.output_min_volts, scenario.pid.output_max_volts)

    def cost(population: np.ndarray) -> np.ndarray:
        return objective(simulate(rig, scenario, population), segments, limits)

    return cost


def tune(
    rig: Rig, scenario: Scenario, settings: TuneSettings = TuneSettings(), cost: CostFunction | None = None
) -> TuneResult:
    """Search the gain box; `cost` replaces the batched closed loop (the benchmark's scalar run)."""
    cost = cost or population_cost(rig, scenario, settings.objective)
    tracker = _BestSoFar()

    def tracked(population: np.ndarray) -> np.ndarray:
        values = cost(population)
        tracker.update(population, np.where(np.isfinite(values), values, np.inf))
        return values

    b = settings.bounds
    lower = np.array([b.kp[0], b.ki[0], b.kd[0]])
    upper = np.array([b.kp[1], b.ki[1], b.kd[1]])
    if settings.method == "fpa":
        result = flower.minimize(tracked, lower, upper, settings.fpa, seed=settings.seed)
    else:
        result = cuckoo.minimize(tracked, lower, upper, settings.csa, seed=settings.seed)
    cumulative = np.cumsum(result.evaluations_per_generation)
    per_generation = np.array([tracker.snapshots[int(n)] for n in cumulative])
    kp, ki, kd = (float(v) for v in result.best_x)
    return TuneResult(
        settings.method, PidGains(kp, ki, kd), float(result.best_cost), result.best_cost_per_generation,
        per_generation, result.evaluations, settings.seed,
    )
