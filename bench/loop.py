"""Benchmark of the control cycle on the simulated rig (prints numbers; not a test).

    .venv/bin/python bench/loop.py [--seconds 5]

1. Virtual time: cycles per second of the whole cycle (read, check, PID, write, record, inbox)
   on the simulated rig, as fast as it goes.
2. Real time at 100 Hz and 1 kHz, in the daemon's control thread with its real-time set-up
   (ufmd.rt: SCHED_FIFO, mlockall, ... as far as the machine allows; the report is printed):
   compute time per cycle from read to write, wake latency (wake minus deadline), overruns and
   missed periods.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time
import warnings

from ufmd.arx import ModelWarning
from ufmd.config import Config, LoopConfig
from ufmd.daemon import build_system
from ufmd.loop import RealClock, VirtualClock
from ufmd.reference import ReferenceConfig
from ufmd.rt import ControlThread, RtConfig


def system_at(period_s: float, cycles: int):
    config = dataclasses.replace(
        Config(),
        loop=dataclasses.replace(LoopConfig(), period_s=period_s),
        reference=ReferenceConfig(kind="square", amplitude_rad=0.3, period_s=14.0),
    )
    system = build_system(config, virtual_time=True)
    system.hal.open()
    system.loop.arm_and_start()
    return system


def virtual_throughput(cycles: int) -> float:
    system = system_at(0.01, cycles)
    started = time.perf_counter()
    system.loop.run(VirtualClock(), lambda: False, max_cycles=cycles)
    return cycles / (time.perf_counter() - started)


def real_time(period_s: float, seconds: float) -> tuple[dict[str, float], str]:
    cycles = round(seconds / period_s)
    system = system_at(period_s, cycles)
    control = ControlThread(system.loop, RealClock(), RtConfig(), lambda: False, max_cycles=cycles)
    report = control.start()
    control.join()
    stats = system.loop.stats
    figures = {**stats.percentiles_us(), "cycles": stats.cycles, "overruns": stats.overruns, "missed": stats.missed_periods}
    return figures, report.summary()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each real-time run")
    parser.add_argument("--virtual-cycles", type=int, default=200_000)
    args = parser.parse_args()
    warnings.simplefilter("ignore", ModelWarning)
    print(f"machine: {platform.node()} {platform.machine()} kernel {platform.release()}, {os.cpu_count()} cpus, python {platform.python_version()}")
    rate = virtual_throughput(args.virtual_cycles)
    print(f"virtual time: {rate:,.0f} cycles/s over {args.virtual_cycles:,} cycles (target >= 50,000)")
    for hz in (100, 1000):
        r, report = real_time(1.0 / hz, args.seconds)
        print(f"{hz} Hz: {report}")
        print(
            f"real time {hz:>4} Hz, {args.seconds:g} s: compute p50 {r['compute_p50_us']:.1f} us "
            f"p99 {r['compute_p99_us']:.1f} us max {r['compute_max_us']:.1f} us (target p50 <= 15, p99 <= 50); "
            f"wake p50 {r['wake_p50_us']:.1f} us p99 {r['wake_p99_us']:.1f} us max {r['wake_max_us']:.1f} us; "
            f"{r['cycles']} cycles, {r['overruns']} overruns, {r['missed']} missed"
        )


if __name__ == "__main__":
    main()
