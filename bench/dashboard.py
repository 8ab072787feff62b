"""Benchmark of `ufmd dashboard` at 1 kHz telemetry (prints numbers; not a test).

    .venv/bin/python bench/dashboard.py [--rounds 10] [--round-seconds 6] [--no-rt]

The daemon's loop at 1 kHz on the simulated rig with its bus process (bench/bus.py's
`loop_with_bus`, the daemon's real-time set-up unless --no-rt), and Debian's headless Chromium
(tests/browser.py). Rounds alternate, as in bench/bus.py: without a dashboard (the browser on a
blank page) and with one (`ufmd dashboard` started and the browser on its page); the first
SETTLE_S of each round, where the dashboard starts or stops, is not measured. It prints:

- the loop's wake and compute figures and overruns in each kind of round, and the median over
  neighbouring pairs of the p99 ratio with/without (bench/bus.py's `print_interleaved`);
- the page's update latency: for each draw of the plots the page records the newest sample
  drawn and when the drawing ended; from that sample's cycle deadline (the loop's grid, on
  CLOCK_MONOTONIC, taken from the loop's first sleep) to then, p50 / p99 / max. It includes the
  bus's batching (10 samples), Zenoh, the dashboard, the WebSocket, the wait for the browser's
  next animation frame and uPlot's drawing of the four charts;
- the CPU time of the dashboard process, and of all the browser's processes, per second of the
  measured part of the rounds with the dashboard (1.00 = one CPU).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from bus import Round, loop_with_bus, measured_round, print_interleaved
from ufmd.arx import ModelWarning
from ufmd.loop import RealClock
from ufmd.rt import RtConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the browser helpers the tests use
from browser import DashboardProcess, missing_browser, open_browser, until  # noqa: E402

SETTLE_S = 2.0  # the start of each round that is not measured (a dashboard starting or stopping)
NO_RT = RtConfig(fifo_priority=0, lock_memory=False, prefault_heap_bytes=0, cpu_dma_latency=False,
                 companion_priority=0)
TICK_S = 1 / os.sysconf("SC_CLK_TCK")


class GridClock(RealClock):
    """The loop's clock, remembering the first deadline it slept to: cycle k's deadline is that
    plus k periods (the loop starts at cycle 0 and keeps its grid when it skips)."""

    def __init__(self) -> None:
        super().__init__()
        self.first_deadline_ns: int | None = None

    def sleep_until(self, deadline_ns: int) -> None:
        if self.first_deadline_ns is None:
            self.first_deadline_ns = deadline_ns
        super().sleep_until(deadline_ns)


def cpu_s(pid: int) -> float:
    """User + system CPU time of one process; 0 for one that is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) * TICK_S


def descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def wall_offset_ms() -> float:
    """CLOCK_REALTIME - CLOCK_MONOTONIC in ms (the page's times are wall-clock)."""
    return float(np.median([time.time() * 1e3 - time.monotonic() * 1e3 for _ in range(9)]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=10, help="rounds, alternately without and with (even)")
    parser.add_argument("--round-seconds", type=float, default=6.0)
    parser.add_argument("--no-rt", action="store_true",
                        help="the loop without the real-time set-up (on a machine whose other work must not be disturbed)")
    args = parser.parse_args()
    if missing_browser():
        sys.exit(f"bench/dashboard.py: {missing_browser()}")
    warnings.simplefilter("ignore", ModelWarning)
    offset_ms = wall_offset_ms()
    clock = GridClock()
    browser = open_browser()
    logs = Path(os.environ.get("TMPDIR", "/tmp"))
    rounds: list[Round] = []
    latency_ms: list[float] = []
    dashboard_cpu_s = browser_cpu_s = loaded_s = 0.0
    try:
        with loop_with_bus(NO_RT if args.no_rt else RtConfig(), clock) as (loop, endpoint, report):
            start_at = time.monotonic() + 1.0
            for k in range(args.rounds):
                begin = start_at + k * args.round_seconds
                time.sleep(max(0.0, begin - time.monotonic()))
                dashboard = None
                if k % 2 == 1:
                    dashboard = DashboardProcess(endpoint, logs / f"bench-dashboard-{os.getpid()}.log")
                    browser.get(dashboard.url)
                time.sleep(max(0.0, begin + SETTLE_S - time.monotonic()))
                if dashboard is not None:
                    until(browser, lambda d: d.execute_script("return window.ufmd.draws.length > 0"), 10.0,
                          "the page drawing")
                    pids = [dashboard.proc.pid] + descendants(browser.service.process.pid)
                    cpu_before = [cpu_s(p) for p in pids]
                measured_from_ms = time.monotonic() * 1e3 + offset_ms
                first, overruns = loop.stats.cycles, loop.stats.overruns
                time.sleep(max(0.0, begin + args.round_seconds - time.monotonic()))
                rounds.append(measured_round(loop, first, overruns))
                if dashboard is not None:
                    used = [cpu_s(p) - before for p, before in zip(pids, cpu_before)]
                    dashboard_cpu_s += used[0]
                    browser_cpu_s += sum(used[1:])
                    loaded_s += args.round_seconds - SETTLE_S
                    first_deadline_ms = clock.first_deadline_ns / 1e6 + offset_ms
                    for draw in browser.execute_script("return window.ufmd.draws"):
                        if draw["at_ms"] >= measured_from_ms:
                            latency_ms.append(draw["at_ms"] - (first_deadline_ms + draw["t"] * 1e3))
                    browser.get("about:blank")
                    dashboard.stop()
    finally:
        browser.quit()
    print(f"loop at 1 kHz on the simulated rig, bus on {endpoint}; rounds without / with the dashboard and its "
          f"page in headless Chromium; kernel {os.uname().release}, {os.cpu_count()} cpus")
    print(report.summary())
    print_interleaved(rounds, ("without", "with   "))
    values = np.array(latency_ms)
    print(f"page update latency (sample's cycle deadline -> drawn), {len(values)} draws: p50 "
          f"{np.percentile(values, 50):.1f} ms, p99 {np.percentile(values, 99):.1f} ms, max {values.max():.1f} ms "
          f"({len(values) / loaded_s:.0f} draws/s)")
    print(f"CPU at 1 kHz telemetry over {loaded_s:g} s: dashboard process {dashboard_cpu_s / loaded_s:.3f} CPU, "
          f"browser (all its processes) {browser_cpu_s / loaded_s:.3f} CPU")


if __name__ == "__main__":
    main()
