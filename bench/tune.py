"""Benchmark of PID tuning (prints numbers; not a test).

    .venv/bin/python bench/tune.py [--scalar-generations 150]

1. A full FPA tuning at the study's settings (N = 10, G = 150, alpha = 0.01, p = 0.8) on the
   paper-fpa2 model: wall time of the first call in this process (it loads numba's compiled
   loop from its cache, or compiles it) and of a second, identical one (target: under 2 s).
2. The same tuning with each candidate evaluated one at a time by the daemon's own loop (the
   scalar PID, the simulated rig, virtual time) in plain Python, and the ratio. The two give the
   same gains, since both compute the same trajectories bit for bit.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np

from ufmd.arx import PAPER_FPA2, ModelWarning
from ufmd.config import Config
from ufmd.daemon import build_system
from ufmd.pid import PidGains
from ufmd.safety import State
from ufmd.tune.closed_loop import ClosedLoopRun, Rig, Scenario
from ufmd.tune.objective import Objective
from ufmd.tune.tuner import TuneSettings, tune


def scalar_cost(scenario: Scenario, objective: Objective):
    """Each candidate through the daemon's loop on the simulated rig, one after the other."""
    segments = scenario.reference.segments(scenario.duration_s)
    limits = (scenario.pid.output_min_volts, scenario.pid.output_max_volts)
    n = scenario.samples

    def cost(population: np.ndarray) -> np.ndarray:
        ys, us, faulted = [], [], []
        for kp, ki, kd in population:
            config = dataclasses.replace(Config(), gains=PidGains(kp, ki, kd), backend_tables={"sim": {"accel_noise_mps2": 0.0}})
            system = build_system(config, virtual_time=True)
            system.hal.open()
            loop = system.loop
            loop.arm_and_start()
            for _ in range(n):
                loop.cycle()
            record = loop.telemetry.since(0)
            failed = record["state"] == State.FAULT
            y, u = record["y_rad"], record["u_volts"]
            y[failed], u[failed] = np.nan, np.nan  # the supervisor stopped the run there
            ys.append(y)
            us.append(u)
            faulted.append(bool(failed.any()))
        run = ClosedLoopRun(scenario.times(), np.array([scenario.reference.value(t) for t in scenario.times()]),
                            np.array(ys), np.array(us), np.array(us), np.zeros(len(ys), dtype=bool), np.array(faulted))
        return objective(run, segments, limits)

    return cost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scalar-generations", type=int, default=150, help="generations of the scalar run")
    args = parser.parse_args()
    warnings.simplefilter("ignore", ModelWarning)
    rig, scenario, settings = Rig.like_sim(PAPER_FPA2), Scenario(), TuneSettings(method="fpa", seed=1)
    started = time.perf_counter()
    first = tune(rig, scenario, settings)
    first_s = time.perf_counter() - started
    started = time.perf_counter()
    second = tune(rig, scenario, settings)
    second_s = time.perf_counter() - started
    print(f"FPA tuning, paper settings ({first.evaluations} evaluations of 21 s at 10 ms): "
          f"first call {first_s:.2f} s, second {second_s:.2f} s (target < 2 s); "
          f"gains Kp={first.gains.kp:.4f} Ki={first.gains.ki:.4f} Kd={first.gains.kd:.4f}, MSE {first.cost:.4e}")
    scalar_settings = dataclasses.replace(settings, fpa=dataclasses.replace(settings.fpa, generations=args.scalar_generations))
    batched_part = tune(rig, scenario, scalar_settings) if args.scalar_generations != 150 else second
    started = time.perf_counter()
    scalar = tune(rig, scenario, scalar_settings, cost=scalar_cost(scenario, settings.objective))
    scalar_s = time.perf_counter() - started
    started = time.perf_counter()
    tune(rig, scenario, scalar_settings)
    batched_s = time.perf_counter() - started
    same = scalar.gains == batched_part.gains
    print(f"one candidate at a time through the daemon's scalar loop, {scalar.evaluations} evaluations: {scalar_s:.2f} s; "
          f"batched (numba) {batched_s:.3f} s; ratio {scalar_s / batched_s:.0f}x; same gains: {same}")


if __name__ == "__main__":
    main()
