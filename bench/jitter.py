"""Wake-latency jitter of ufmd's loop against the machine's own limit (prints numbers; not a test).

    .venv/bin/python bench/jitter.py [--seconds 60] [--rounds 60] [--minutes 10] [--priority 80] [--cpu N]

1. 1 kHz, the same total duration each: `cyclictest` (rt-tests: one SCHED_FIFO thread,
   clock_nanosleep to absolute deadlines, mlockall, /dev/cpu_dma_latency at 0) and ufmd's loop on
   the simulated rig in its control thread with the daemon's real-time set-up, at the same
   priority and on the same CPU. The two alternate in `--rounds` slices (A B, B A, ...) so that a
   shared machine's load changes hit both alike. Wake latency is wake time minus deadline for
   both. Target: ufmd's p99 within 1.5x of cyclictest's. On a shared VM the host takes the CPU
   away for milliseconds, in bursts that decide which program's p99 they land in: hence
   many short slices, and the next part.
2. 1 kHz, both at once on the same CPU for `--seconds`, cyclictest one priority above: both
   see the same host bursts.
3. 100 Hz for `--minutes` (default 10) each, alternating the same way: ufmd's overruns and
   missed periods (target: none) beside cyclictest's wakes a whole period late, which no code
   in the loop could have avoided.

Run it as root (or with CAP_SYS_NICE and CAP_IPC_LOCK) to get SCHED_FIFO; the output says
whether it was obtained.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import re
import shutil
import subprocess
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ufmd.arx import ModelWarning
from ufmd.config import Config, LoopConfig
from ufmd.daemon import build_system
from ufmd.inbox import Arm, Start
from ufmd.loop import LoopStats
from ufmd.rt import ControlThread, RtConfig, RtReport

QUANTILES = (50.0, 99.0, 99.9)
CYCLICTEST_LINE = re.compile(r"^\s*0:\s*\d+:\s*(\d+)\s*$", re.M)


@dataclass(frozen=True)
class UfmdRun:
    wake_us: np.ndarray
    compute_us: np.ndarray
    overruns: int
    missed_periods: int
    report: RtReport


def ufmd_loop(period_s: float, seconds: float, rt_config: RtConfig) -> UfmdRun:
    """The daemon's loop on the simulated rig, in a ControlThread with the daemon's set-up."""
    cycles = round(seconds / period_s)
    config = dataclasses.replace(Config(), loop=dataclasses.replace(LoopConfig(), period_s=period_s), rt=rt_config)
    system = build_system(config, virtual_time=False)
    loop = system.loop
    loop.stats = LoopStats(window=cycles)
    system.hal.open()
    try:
        for command in (Arm(), Start()):
            loop.inbox.put(command)
        loop.apply_inbox()
        control = ControlThread(loop, system.clock, rt_config, lambda: False, max_cycles=cycles)
        report = control.start()
        control.done.wait()
        control.join()
    finally:
        system.hal.close()
    wake_ns, compute_ns = loop.stats.recent()
    return UfmdRun(wake_ns / 1e3, compute_ns / 1e3, loop.stats.overruns, loop.stats.missed_periods, report)


class Cyclictest:
    """One cyclictest run in the background; `latencies_us` waits for it and parses its
    verbose output (per-cycle latencies, measured in ns)."""

    def __init__(self, binary: str, period_s: float, seconds: float, priority: int, cpu: int) -> None:
        self.command = [binary, "-q", "-v", "-N", "-m", "-t", "1", "-p", str(priority), "-a", str(cpu),
                        "-i", str(round(period_s * 1e6)), "-l", str(round(seconds / period_s))]
        self.timeout_s = seconds * 3 + 30
        self._process = subprocess.Popen(self.command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def latencies_us(self) -> np.ndarray:
        try:
            out, err = self._process.communicate(timeout=self.timeout_s)
        finally:
            if self._process.poll() is None:
                self._process.kill()
                self._process.communicate()
        if self._process.returncode != 0:
            raise RuntimeError(f"{' '.join(self.command)} failed ({self._process.returncode}): {err.strip()}")
        return np.array([int(v) for v in CYCLICTEST_LINE.findall(out)], dtype=float) / 1e3


def distribution(name: str, us: np.ndarray) -> str:
    p50, p99, p999 = np.percentile(us, QUANTILES)
    return f"  {name:<11} {len(us):>8} {p50:>9.1f} {p99:>9.1f} {p999:>9.1f} {us.max():>9.1f}"


def kernel_text() -> str:
    uname = os.uname()
    preempt_rt = "PREEMPT_RT" in uname.version or os.path.exists("/sys/kernel/realtime")
    return f"{uname.release} ({uname.version}); PREEMPT_RT: {'yes' if preempt_rt else 'no'}"


@dataclass(frozen=True)
class Comparison:
    """Both programs' rounds, in order; `cyclictest_us` is empty where cyclictest is missing."""

    ufmd: tuple[UfmdRun, ...]
    cyclictest_us: tuple[np.ndarray, ...]


def interleaved(period_s: float, total_s: float, args: argparse.Namespace, rt_config: RtConfig, binary: str | None) -> Comparison:
    """ufmd and cyclictest for `total_s` each at `period_s`, alternating in `args.rounds` slices."""
    slice_s = total_s / args.rounds
    runs: list[UfmdRun] = []
    ct: list[np.ndarray] = []
    print(f"{args.rounds} rounds of {slice_s:g} s each for ufmd and for cyclictest, alternating")
    for i in range(args.rounds):
        for who in ("ufmd", "cyclictest") if i % 2 == 0 else ("cyclictest", "ufmd"):
            if who == "ufmd":
                runs.append(ufmd_loop(period_s, slice_s, rt_config))
            elif binary is not None:
                ct.append(Cyclictest(binary, period_s, slice_s, args.priority, args.cpu).latencies_us())
        line = f"  round {i + 1}: ufmd p99 {np.percentile(runs[-1].wake_us, 99):.1f} us"
        if ct:
            line += f", cyclictest p99 {np.percentile(ct[-1], 99):.1f} us"
        print(line, flush=True)
    print(f"ufmd {runs[-1].report.summary()}")
    return Comparison(tuple(runs), tuple(ct))


def table(title: str, ufmd_us: np.ndarray, cyclictest_us: np.ndarray | None) -> float | None:
    """The two distributions and their ratio; returns the p99 ratio."""
    print(f"\n  {title:<14} samples   p50 us    p99 us  p99.9 us    max us")
    print(distribution("ufmd", ufmd_us))
    if cyclictest_us is None:
        return None
    print(distribution("cyclictest", cyclictest_us))
    ratios = np.percentile(ufmd_us, QUANTILES) / np.percentile(cyclictest_us, QUANTILES)
    print(f"  {'ratio':<11} {'':>8} {ratios[0]:>9.2f} {ratios[1]:>9.2f} {ratios[2]:>9.2f} {ufmd_us.max() / cyclictest_us.max():>9.2f}")
    return float(ratios[1])


def late_wakes(wake_us: np.ndarray, period_s: float) -> str:
    """How many wakes came a whole period late or more: the slot was lost before the loop ran."""
    return f"{np.count_nonzero(wake_us >= period_s * 1e6)} of {len(wake_us)} wakes a whole period late or more"


def verdict(ratio: float) -> str:
    return f"{ratio:.2f} (target <= 1.5: {'met' if ratio <= 1.5 else 'NOT met'})"


def compare_at_1khz(args: argparse.Namespace, rt_config: RtConfig, binary: str | None) -> None:
    print("\n1 kHz: wake latency against cyclictest's")
    result = interleaved(1e-3, args.seconds, args, rt_config, binary)
    ufmd_all = np.concatenate([r.wake_us for r in result.ufmd])
    if not result.cyclictest_us:
        table("all rounds", ufmd_all, None)
        return
    ratio = table("all rounds", ufmd_all, np.concatenate(result.cyclictest_us))
    print(f"ufmd p99 / cyclictest p99, interleaved: {verdict(ratio)}")


def together_at_1khz(args: argparse.Namespace, rt_config: RtConfig, binary: str) -> None:
    """Both at once on the same CPU, cyclictest one priority above: the same host noise for both
    (each may delay the other by the few microseconds it runs, should their wakes coincide)."""
    print(f"\n1 kHz, both at the same time for {args.seconds:g} s on CPU {args.cpu}, cyclictest at priority {args.priority + 1}")
    background = Cyclictest(binary, 1e-3, args.seconds, args.priority + 1, args.cpu)
    run = ufmd_loop(1e-3, args.seconds, rt_config)
    ratio = table("together", run.wake_us, background.latencies_us())
    print(f"ufmd p99 / cyclictest p99, together: {verdict(ratio)}")


def overruns_at_100hz(args: argparse.Namespace, rt_config: RtConfig, binary: str | None) -> None:
    period_s = 0.01
    print(f"\n100 Hz: overruns over {args.minutes:g} min")
    result = interleaved(period_s, args.minutes * 60, args, rt_config, binary)
    wake_us = np.concatenate([r.wake_us for r in result.ufmd])
    compute_us = np.concatenate([r.compute_us for r in result.ufmd])
    table("all rounds", wake_us, np.concatenate(result.cyclictest_us) if result.cyclictest_us else None)
    print(
        f"ufmd: {len(wake_us)} cycles, {sum(r.overruns for r in result.ufmd)} overruns, "
        f"{sum(r.missed_periods for r in result.ufmd)} missed periods (target: 0); {late_wakes(wake_us, period_s)}; "
        f"compute p99 {np.percentile(compute_us, 99):.1f} us, max {compute_us.max():.1f} us"
    )
    if result.cyclictest_us:
        print(f"cyclictest: {late_wakes(np.concatenate(result.cyclictest_us), period_s)} (the machine's own misses)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0, help="1 kHz: total seconds for each of the two")
    parser.add_argument("--rounds", type=int, default=60, help="alternating slices of each comparison")
    parser.add_argument("--minutes", type=float, default=10.0, help="100 Hz: total minutes for each of the two; 0 skips it")
    parser.add_argument("--priority", type=int, default=RtConfig().fifo_priority, help="SCHED_FIFO priority of both")
    parser.add_argument("--cpu", type=int, default=max(os.sched_getaffinity(0)), help="CPU both run on")
    args = parser.parse_args()
    warnings.simplefilter("ignore", ModelWarning)
    rt_config = dataclasses.replace(RtConfig(), fifo_priority=args.priority, cpus=(args.cpu,))
    binary = shutil.which("cyclictest")
    print(f"machine: {platform.node()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, python {platform.python_version()}")
    print(f"kernel: {kernel_text()}")
    print(f"both: SCHED_FIFO {args.priority} on CPU {args.cpu}, memory locked, /dev/cpu_dma_latency 0")
    if binary is None:
        print("cyclictest: not found; install it with `apt-get install rt-tests` (Debian, Ubuntu) "
              "or `dnf install realtime-tests` (Fedora); ufmd's figures follow alone")
    started = time.monotonic()
    compare_at_1khz(args, rt_config, binary)
    if binary is not None:
        together_at_1khz(args, rt_config, binary)
    if args.minutes > 0:
        overruns_at_100hz(args, rt_config, binary)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}; {time.monotonic() - started:.0f} s in all")


if __name__ == "__main__":
    main()
