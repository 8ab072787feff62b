"""Benchmark of the DAQ drivers against their emulated devices (a script that prints numbers,
not a test): the per-cycle exchange time, and the highest loop rate each link sustains without
overruns on this machine.

    .venv/bin/python bench/drivers.py [--cycles N] [--seconds S] [--rates 100,250,...]

Links measured: serial over a pseudo-terminal with the board in a process of its own (as a
real board is a device of its own), serial with the board in this process, and CAN over
python-can's virtual bus (which reaches this process only, so the node is in it). An exchange
is one `read()` (request → sample) and one `write()` (command sent), timed from before the
read to after the write, paced by absolute deadlines as the daemon's loop is.

The rate sweep runs the daemon's own loop (ufmd.daemon.build_system, real clock) on the
bang-bang reference at each rate for S seconds, the device stepping its rig once per read, with
deadlines long enough that a stall of the machine shows as overruns rather than a timeout, and
the simulated rig first (no link), which shows what the machine itself sustains. It reports overruns (cycles that ended after the next deadline), missed periods (deadlines a late
wake skipped) and any fault; a rate is sustained when it has none of them.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import select
import subprocess
import sys
import tempfile
import time
import uuid
import warnings
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.signal import BadCoefficients

# This script is named like the `drivers` package it measures; run as a script, its own folder
# comes first on sys.path and would shadow the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from drivers.can_daq import CanDaq, CanDaqConfig  # noqa: E402
from drivers.daq import DaqHal  # noqa: E402
from drivers.serial_daq import SerialDaq, SerialDaqConfig  # noqa: E402
from hal_sim.can_device import CanDevice  # noqa: E402
from hal_sim.daq_device import DeviceConfig  # noqa: E402
from hal_sim.serial_device import SerialDevice  # noqa: E402
from ufmd.arx import ModelWarning  # noqa: E402
from ufmd.config import parse  # noqa: E402
from ufmd.daemon import build_system  # noqa: E402
from ufmd.loop import RealClock  # noqa: E402
from ufmd.safety import State  # noqa: E402

LINKS = ("serial (board in its own process)", "serial (board in this process)", "can (virtual bus, this process)")
SIM = "sim (no link: the machine's floor)"


@dataclasses.dataclass(frozen=True)
class Endpoint:
    """Where a driver finds its device: a backend name and its [table]."""

    backend: str
    table: dict[str, object]


@contextlib.contextmanager
def device(link: str, period_s: float) -> Iterator[Endpoint]:
    """An emulated device in lockstep, its rig at `period_s`, for the duration of the block."""
    config = DeviceConfig(period_s=period_s, clock="lockstep")
    if link == SIM:
        yield Endpoint("sim", {})
    elif link.startswith("serial (board in its own process)"):
        with _board_process(period_s) as port:
            yield Endpoint("serial", {"port": port})
    elif link.startswith("serial"):
        with SerialDevice(config) as board:
            yield Endpoint("serial", {"port": board.port})
    else:
        with CanDevice(config, channel=f"bench-{uuid.uuid4().hex}") as node:
            yield Endpoint("can", {"interface": "virtual", "channel": node.channel})


@contextlib.contextmanager
def _board_process(period_s: float) -> Iterator[str]:
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "device.toml"
        config.write_text(f"[device]\nperiod_s = {period_s!r}\n")
        board = subprocess.Popen(
            [sys.executable, "-m", "ufmd", "sim-device", "serial", "--lockstep", "--config", str(config)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )
        try:
            ready, _, _ = select.select([board.stdout], [], [], 30.0)
            line = board.stdout.readline() if ready else ""
            if " on " not in line:
                raise RuntimeError(f"the board process did not start: {line!r}")
            yield line.split(" on ")[1].split(",")[0]
        finally:
            board.terminate()
            board.communicate(timeout=10.0)


def driver(endpoint: Endpoint, period_s: float) -> DaqHal:
    """A driver whose deadlines do not end the timing run: it measures time, not faults."""
    timing = {"exchange_timeout_s": 0.5, "watchdog_s": 5.0}
    if endpoint.backend == "serial":
        return SerialDaq(SerialDaqConfig(**endpoint.table, **timing), period_s)  # type: ignore[arg-type]
    return CanDaq(CanDaqConfig(**endpoint.table, **timing), period_s)  # type: ignore[arg-type]


def paced(clock: RealClock, cycles: int, period_s: float) -> Iterator[int]:
    """Wake at absolute deadlines `period_s` apart, skipping those a late wake has passed (as
    the daemon's loop does), so that one stall is counted once; yields each wake's lateness, ns."""
    period_ns = round(period_s * 1e9)
    deadline_ns = clock.now_ns() + period_ns
    for _ in range(cycles):
        clock.sleep_until(deadline_ns)
        late_ns = clock.now_ns() - deadline_ns
        yield late_ns
        deadline_ns += period_ns * (1 + late_ns // period_ns)


def wake_latency_us(cycles: int, period_s: float) -> np.ndarray:
    """How late the real clock wakes at absolute deadlines with no I/O: this machine's floor."""
    return np.fromiter(paced(RealClock(), cycles, period_s), dtype=float, count=cycles) / 1e3


def exchange_times_us(link: str, cycles: int, period_s: float) -> np.ndarray:
    """read() + write() of `cycles` cycles paced at `period_s`, in µs."""
    clock = RealClock()
    times = np.empty(cycles)
    with device(link, period_s) as endpoint:
        hal = driver(endpoint, period_s)
        hal.open()
        try:
            for k, _ in enumerate(paced(clock, cycles, period_s)):
                began = time.perf_counter_ns()
                hal.read(k * period_s)
                hal.write(0.5)
                times[k] = (time.perf_counter_ns() - began) / 1e3
        finally:
            hal.close()
    return times


@dataclasses.dataclass(frozen=True)
class RateResult:
    rate_hz: float
    cycles: int
    overruns: int
    missed_periods: int
    compute_p99_us: float
    fault: str


def run_at_rate(link: str, rate_hz: float, seconds: float) -> RateResult:
    period_s = 1.0 / rate_hz
    cycles = round(seconds * rate_hz)
    with device(link, period_s) as endpoint:
        table = dict(endpoint.table)
        if endpoint.backend != "sim":  # deadlines that let a stall show as overruns, not end the run
            table.update(exchange_timeout_s=0.5, watchdog_s=5.0)
        lines = (f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v!r}" for k, v in table.items())
        config = parse(
            f'[loop]\nperiod_s = {period_s!r}\n[hal]\nbackend = "{endpoint.backend}"\n[{endpoint.backend}]\n'
            + "\n".join(lines) + "\n",
            f"<bench {link} {rate_hz:g} Hz>",
        )
        system = build_system(config, virtual_time=False)
        loop = system.loop
        system.hal.open()
        try:
            loop.arm_and_start()
            loop.run(system.clock, lambda: loop.supervisor.state is State.FAULT, cycles)
        finally:
            system.hal.close()
    stats = loop.stats
    return RateResult(
        rate_hz, stats.cycles, stats.overruns, stats.missed_periods,
        stats.percentiles_us().get("compute_p99_us", math.nan), loop.supervisor.fault_reason,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=3000, help="exchanges timed per link (default 3000)")
    parser.add_argument("--pace-hz", type=float, default=500.0, help="rate at which they are paced (default 500 Hz)")
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds of loop per rate in the sweep (default 3)")
    parser.add_argument("--rates", default="50,100,200,500,1000,2000", help="loop rates to try, in Hz, increasing")
    args = parser.parse_args()
    warnings.simplefilter("ignore", ModelWarning)
    warnings.simplefilter("ignore", BadCoefficients)  # scipy, resampling the model to fast rates
    sys.setswitchinterval(0.0005)  # as the daemon sets it for its control thread
    rates = [float(r) for r in args.rates.split(",")]

    print(f"per-cycle exchange (read + write), {args.cycles} cycles paced at {args.pace_hz:g} Hz, in µs")
    print(f"{'link':40} {'p50':>8} {'p99':>8} {'p99.9':>8} {'max':>8}")
    rows = [("(no link: wake latency at the deadlines)", wake_latency_us(args.cycles, 1.0 / args.pace_hz))]
    rows += [(link, exchange_times_us(link, args.cycles, 1.0 / args.pace_hz)) for link in LINKS]
    for name, t in rows:
        p50, p99, p999 = np.percentile(t, (50, 99, 99.9))
        print(f"{name:40} {p50:8.1f} {p99:8.1f} {p999:8.1f} {t.max():8.1f}", flush=True)

    print(f"\nloop rate sweep: the daemon's loop, {args.seconds:g} s per rate")
    for link in (SIM,) + LINKS:
        sustained = []
        for rate in rates:
            r = run_at_rate(link, rate, args.seconds)
            ok = r.overruns == 0 and r.missed_periods == 0 and not r.fault
            if ok:
                sustained.append(rate)
            print(
                f"{link:40} {rate:6g} Hz: {r.cycles:6d} cycles, {r.overruns:4d} overruns, {r.missed_periods:5d} missed, "
                f"read-to-write p99 {r.compute_p99_us:8.1f} µs  {'ok' if ok else 'FAILS'}"
                + (f" ({r.fault})" if r.fault else ""),
                flush=True,
            )
        best = f"{max(sustained):g} Hz" if sustained else "none"
        print(f"{link:40} highest rate without overruns, missed periods or faults: {best}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
