"""Benchmark of a gain set's prediction on the simulated twin, as the bus process runs it
(prints numbers; not a test).

    .venv/bin/python bench/prediction.py [--config systemd/ufmd-sim.toml] [--runs 20]
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/prediction.py   # BLAS as the bus process has it

Wall time and CPU time (of every thread of this process) per prediction, in the same run. The
CPU beyond the wall time is OpenBLAS's pool spinning after the prediction's few tiny calls (the
model's poles, the link's expm); the daemon spawns its bus process with OPENBLAS_NUM_THREADS=1.
"""

from __future__ import annotations

import argparse
import os
import time

from ufmd import config as config_mod
from ufmd.pid import PidGains
from ufmd.predict import TripPredictor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="systemd/ufmd-sim.toml")
    parser.add_argument("--runs", type=int, default=20)
    args = parser.parse_args()
    predict = TripPredictor(config_mod.load(args.config))
    predict(PidGains(5.0, 4.0, 0.6))  # the first builds what later ones reuse (imports, caches)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for i in range(args.runs):
        predict(PidGains(2.0 + 4.0 * i / args.runs, 4.0, 0.6))
    wall_ms = (time.perf_counter() - wall0) / args.runs * 1e3
    cpu_ms = (time.process_time() - cpu0) / args.runs * 1e3
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "OpenBLAS's default")
    print(f"{args.runs} predictions of {predict.horizon_s:g} s ({predict.cycles} cycles), OPENBLAS_NUM_THREADS={blas}: "
          f"{wall_ms:.1f} ms wall, {cpu_ms:.1f} ms CPU each ({cpu_ms / wall_ms:.2f} CPU per wall)")


if __name__ == "__main__":
    main()
