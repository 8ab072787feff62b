"""Benchmark of the identification sweep (prints numbers; not a test).

The study's full sweep, orders 2-10 with CSA and FPA at its budgets (N = 20, G = 600), on
the DaISy robot-arm record and on simulated rig data (the paper's FPA ARX(2) model driven by a
seeded PRBS, with encoder-like output noise): wall time, and the one-step modelling MSE each
method reached at each order (median over five seeds) beside the least-squares one. Then the
same sweep with NiaPy 2.7.1's CuckooSearch and FlowerPollinationAlgorithm on the same
objective, box and budgets (install with `pip install -e '.[bench]'`; skipped without it).

    .venv/bin/python bench/ident.py [--seeds 5] [--no-niapy]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ufmd.arx import PRESETS
from ufmd.ident.data import IoRecord, load, simulated_record
from ufmd.ident.estimate import EstimationOptions, estimate
from ufmd.ident.objective import ArxStructure, OneStepCost
from ufmd.ident.sweep import SweepOptions, run_sweep, search_seed
from ufmd.ident.validation import Split
from ufmd.optimize.cuckoo import CuckooOptions
from ufmd.optimize.flower import FlowerOptions
from ufmd.reference import prbs

ORDERS = tuple(range(2, 11))
SEARCHES = ("csa", "fpa")
ROBOT_ARM = Path(__file__).resolve().parents[1] / "tests" / "data" / "robot_arm.dat"  # provenance: tests/data/README.md

#: (order, method) -> MSE reached with one seed
Sweep = dict[tuple[int, str], float]


@dataclass(frozen=True)
class Timed:
    mse: Sweep
    wall_s: float


def records() -> list[IoRecord]:
    rig = simulated_record(PRESETS["paper-fpa2"], prbs(1024, 1.0, 10, seed=0), seed=0)
    return [load(ROBOT_ARM, ts_s=0.01), rig]


def costs(record: IoRecord, split: int) -> dict[int, OneStepCost]:
    return {n: OneStepCost.build(record.u, record.y, ArxStructure.of_order(n), split) for n in ORDERS}


def ufmd_sweep(record: IoRecord, split: int, seed: int, options: EstimationOptions) -> Timed:
    """Estimation only, as NiaPy is timed: build each order's cost, run both searches."""
    started = time.perf_counter()
    mse: Sweep = {}
    for order, cost in costs(record, split).items():
        for method in SEARCHES:
            found = estimate(method, cost, options, search_seed(seed, order, method), record.ts_s)
            mse[order, method] = found.modelling_mse
    return Timed(mse, time.perf_counter() - started)


def niapy_sweep(record: IoRecord, split: int, seed: int, options: EstimationOptions) -> Timed:
    from niapy.algorithms.basic import CuckooSearch, FlowerPollinationAlgorithm
    from niapy.problems import Problem
    from niapy.task import Task

    class OneStep(Problem):
        def __init__(self, cost: OneStepCost, lower: np.ndarray, upper: np.ndarray) -> None:
            super().__init__(len(lower), lower, upper)
            self.cost = cost

        def _evaluate(self, x: np.ndarray) -> float:
            return float(self.cost(x[None, :])[0])

    c, f = options.cuckoo, options.flower
    makers: dict[str, Callable[[int], object]] = {
        "csa": lambda s: CuckooSearch(population_size=c.population, pa=c.pa, seed=s),
        "fpa": lambda s: FlowerPollinationAlgorithm(population_size=f.population, p=f.p, seed=s),
    }
    generations = {"csa": c.generations, "fpa": f.generations}
    started = time.perf_counter()
    mse: Sweep = {}
    for order, cost in costs(record, split).items():
        box = options.bounds.box(cost.structure)
        for method in SEARCHES:
            task = Task(problem=OneStep(cost, box.lower, box.upper), max_iters=generations[method])
            _, best = makers[method](search_seed(seed, order, method)).run(task)
            mse[order, method] = float(best)
    return Timed(mse, time.perf_counter() - started)


def median_sweep(runs: list[Timed]) -> Sweep:
    return {key: statistics.median(r.mse[key] for r in runs) for key in runs[0].mse}


def full_sweep_wall_s(record: IoRecord, seed: int) -> float:
    started = time.perf_counter()
    run_sweep(record, SweepOptions(orders=ORDERS, methods=SEARCHES, seed=seed))
    return time.perf_counter() - started


def report(record: IoRecord, seeds: int, with_niapy: bool) -> bool:
    split = Split().index(record.samples)
    paper = EstimationOptions()
    ls = {n: c.least_squares_mse for n, c in costs(record, split).items()}
    box_floor = {}
    for n, c in costs(record, split).items():
        found = estimate("ls", c, paper, None, record.ts_s)
        box_floor[n] = found.box_optimum_mse
    ours = [ufmd_sweep(record, split, s, paper) for s in range(seeds)]
    wide_step = replace(paper, cuckoo=CuckooOptions(alpha=0.01))
    ours_alpha = [ufmd_sweep(record, split, s, wide_step) for s in range(seeds)]
    as_coded = replace(paper, flower=FlowerOptions(local_from="last-candidate"))
    ours_coded = [ufmd_sweep(record, split, s, as_coded) for s in range(seeds)]
    full = [full_sweep_wall_s(record, s) for s in range(seeds)]
    print(f"\n== {record.source}: {record.samples} samples, split at {split}, box {paper.bounds.describe()}")
    print(f"ufmd CSA+FPA, orders 2-10, N=20, G=600: estimation {statistics.median(r.wall_s for r in ours):.3f} s "
          f"(median of {seeds}; min {min(r.wall_s for r in ours):.3f}, max {max(r.wall_s for r in ours):.3f}); "
          f"with validation (run_sweep) {statistics.median(full):.3f} s")
    med, med_alpha, med_coded = median_sweep(ours), median_sweep(ours_alpha), median_sweep(ours_coded)
    nia = None
    if with_niapy:
        nia_runs = [niapy_sweep(record, split, s, paper) for s in range(seeds)]
        nia = median_sweep(nia_runs)
        print(f"NiaPy 2.7.1 CuckooSearch+FlowerPollinationAlgorithm, same sweep: "
              f"{statistics.median(r.wall_s for r in nia_runs):.3f} s (median of {seeds})")
    header = f"{'order':>5} {'LS MSE':>11} {'box optimum':>11} {'CSA':>11} {'CSA a=0.01':>11} {'FPA':>11} {'FPA as code':>11}"
    if nia:
        header += f" {'NiaPy CSA':>11} {'NiaPy FPA':>11}  ufmd <= NiaPy"
    print(f"median modelling MSE over {seeds} seeds (CSA, FPA: the defaults, alpha = 0.001 as in the study; "
          f"'CSA a=0.01': the step scale NiaPy fixes; 'FPA as code': local move from the last candidate, "
          f"as fpa_demo.m and NiaPy do)")
    print(header)
    all_good = True
    for n in ORDERS:
        line = (f"{n:>5} {ls[n]:>11.4e} {box_floor[n]:>11.4e} {med[n, 'csa']:>11.4e} "
                f"{med_alpha[n, 'csa']:>11.4e} {med[n, 'fpa']:>11.4e} {med_coded[n, 'fpa']:>11.4e}")
        if nia:
            good = {m: med[n, m] <= nia[n, m] for m in SEARCHES}
            all_good &= all(good.values())
            line += (f" {nia[n, 'csa']:>11.4e} {nia[n, 'fpa']:>11.4e}  "
                     f"CSA {'yes' if good['csa'] else 'NO'}, FPA {'yes' if good['fpa'] else 'NO'}")
        print(line)
    return all_good


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--no-niapy", action="store_true")
    args = parser.parse_args()
    with_niapy = not args.no_niapy
    if with_niapy:
        try:
            import niapy  # noqa: F401
        except ImportError:
            print("NiaPy is not installed (pip install -e '.[bench]'): comparing without it", file=sys.stderr)
            with_niapy = False
    verdicts = [report(record, args.seeds, with_niapy) for record in records()]
    if with_niapy:
        print(f"\nmedian MSE no worse than NiaPy's at every order and for both methods: "
              f"{'yes' if all(verdicts) else 'NO'} (robot arm, simulated rig: {verdicts})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
