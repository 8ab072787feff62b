"""Benchmark of the Zenoh interface's effect on the loop (prints numbers; not a test).

    .venv/bin/python bench/bus.py [--rounds 20] [--round-seconds 3]

    .venv/bin/python bench/bus.py --load subscriber   # the loaded rounds: a telemetry subscriber only
    .venv/bin/python bench/bus.py --load requests     # the loaded rounds: the request flood only
    .venv/bin/python bench/bus.py --load burner       # the same rounds, loaded by a CPU burner instead

The daemon's loop at 1 kHz on the simulated rig, in its control thread with the daemon's
real-time set-up, with its bus process on a loopback port (the daemon's own `start_bus`: the
control process holds no Zenoh; the bus reads telemetry from shared memory). Another process alternates, round by round,
between idle and loaded: a telemetry subscriber, 100 gain requests and 50 status queries a second
(`--load bus`, the default), or one of the two (`subscriber`, `requests`).
This VM's stalls come in bursts that last seconds, so one quiet run against one loaded run says
more about the machine than about the bus: the rounds interleave, and the ratio printed is the
median over pairs of neighbouring rounds of loaded p99 / idle p99 (target <= 1.25), next to the
p99s over all idle and all loaded rounds. Then telemetry loss (sequence gaps the subscriber saw;
target none) and the round trip of a gain request: from sending it to the reply, which the
daemon sends at the cycle boundary where the gains take effect (an upper bound of request →
application).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import threading
import time
import warnings
from typing import Iterator

import numpy as np

from ufmd.arx import ModelWarning
from ufmd.bus_config import BusConfig, free_loopback_endpoint
from ufmd.config import Config, DaemonConfig, LoopConfig
from ufmd.daemon import build_system, start_bus
from ufmd.loop import ControlLoop, RealClock
from ufmd.reference import ReferenceConfig
from ufmd.rt import ControlThread, RtConfig, RtReport

SETTLE_S = 0.3  # the start of each round that is not measured (the load starting or stopping)


def burn(start_at: float, rounds: int, round_s: float) -> None:
    """`--load burner`: the loaded rounds burn a CPU instead (what any busy neighbour costs the
    loop on this machine, for comparison). Prints the JSON line `main` expects, without traffic."""
    for k in range(rounds):
        begin = start_at + k * round_s
        while time.monotonic() < begin:
            time.sleep(0.001)
        while k % 2 == 1 and time.monotonic() < begin + round_s:
            pass
    print(json.dumps({"received": 0, "lost": 0, "gain_requests": 0, "gain_replies": 0, "status_queries": 0,
                      "bus": {"telemetry_lost": 0, "publish_errors": 0}, "rtt_p50_ms": None, "rtt_p99_ms": None}))


def load(endpoint: str, start_at: float, rounds: int, round_s: float, subscribe: bool, ask: bool) -> None:
    """The client side, in its own process; odd rounds are loaded, by a telemetry subscriber
    (`subscribe`) and/or the request flood (`ask`). Prints one JSON line."""
    from ufmd import messages
    from ufmd.client import Client
    from ufmd.pid import PidGains

    gains = [PidGains(6.0, 4.4613, 0.5), PidGains(6.0, 4.4, 0.5)]
    rtt_ms: list[float] = []
    sent = received = lost = status_queries = 0
    with Client(connect=(endpoint,), timeout_s=2.0) as client:
        for k in range(rounds):
            begin = start_at + k * round_s
            while time.monotonic() < begin:
                time.sleep(0.001)
            if k % 2 == 0:
                continue  # idle round: nothing subscribed, nothing asked
            subscriber = client.subscribe_telemetry(depth=4096) if subscribe else None
            pending: list[tuple[float, object]] = []
            next_seq = None
            tick = 0
            while (now := time.monotonic()) < begin + round_s:
                while subscriber is not None and (sample := subscriber.try_recv()) is not None:
                    batch = client.decode_sample(sample)
                    if next_seq is not None and batch["seq"] > next_seq:
                        lost += batch["seq"] - next_seq
                    next_seq = batch["seq"] + batch["n"]
                    received += batch["n"]
                still = []
                for t_sent, handle in pending:
                    if handle.try_recv() is None:
                        still.append((t_sent, handle))
                    else:
                        rtt_ms.append((time.monotonic() - t_sent) * 1e3)
                pending = still
                if not ask or now < begin + tick / 200:  # a 200 Hz schedule: gains every 2nd tick, status every 4th
                    time.sleep(0.0002)
                    continue
                if tick % 2 == 0:
                    payload = messages.encode({"v": 1, **messages.gains_map(gains[tick // 2 % 2])}, "msgpack")
                    pending.append((time.monotonic(), client.session.get(client.keys.gains_set, payload=payload, timeout=2.0)))
                    sent += 1
                if tick % 4 == 0:
                    client.session.get(client.keys.status, timeout=2.0)
                    status_queries += 1
                tick += 1
            if subscriber is not None:
                subscriber.undeclare()
            end = time.monotonic() + 2.0
            while pending and time.monotonic() < end:
                pending = [(t, h) for t, h in pending if h.try_recv() is None]
                time.sleep(0.001)
        bus_counters = client.status()["bus"]
    print(json.dumps({"received": received, "lost": lost, "gain_requests": sent, "gain_replies": len(rtt_ms),
                      "bus": bus_counters,
                      "status_queries": status_queries,
                      "rtt_p50_ms": float(np.percentile(rtt_ms, 50)) if rtt_ms else None,
                      "rtt_p99_ms": float(np.percentile(rtt_ms, 99)) if rtt_ms else None}))


@contextlib.contextmanager
def loop_with_bus(rt: RtConfig, clock: RealClock | None = None) -> Iterator[tuple[ControlLoop, str, RtReport]]:
    """The daemon's loop at 1 kHz on the simulated rig, running its square reference in its
    control thread (with `rt`'s set-up), and its bus process on a free loopback port: the loop,
    the endpoint and what the set-up obtained; all stopped at the end."""
    endpoint = free_loopback_endpoint()
    config = dataclasses.replace(
        Config(),
        daemon=dataclasses.replace(DaemonConfig(), state_dir=""),
        loop=dataclasses.replace(LoopConfig(), period_s=0.001),
        reference=ReferenceConfig(kind="square", amplitude_rad=0.3, period_s=14.0),
        bus=dataclasses.replace(BusConfig(), listen=(endpoint,)),
    )
    system = build_system(config, virtual_time=False, shared_ring=True)
    loop = system.loop
    system.hal.open()
    bus, link = start_bus(system, None, None)
    loop.arm_and_start()
    stop = threading.Event()
    control = ControlThread(loop, clock or RealClock(), rt, stop.is_set)
    try:
        yield loop, endpoint, control.start()
    finally:
        stop.set()
        control.join()
        link.close()
        bus.stop()
        system.hal.close()


@dataclasses.dataclass(frozen=True)
class Round:
    wake_us: np.ndarray
    compute_us: np.ndarray
    overruns: int


def measured_round(loop: ControlLoop, first_cycle: int, overruns_before: int) -> Round:
    """The cycles since `first_cycle` (taken at once, before the statistics' ring moves on)."""
    stats = loop.stats
    end = stats.cycles
    idx = np.arange(max(first_cycle, end - stats.window), end) % stats.window
    return Round(stats.wake_latency_ns[idx] / 1e3, stats.compute_ns[idx] / 1e3, stats.overruns - overruns_before)


def print_interleaved(rounds: list[Round], names: tuple[str, str] = ("idle  ", "loaded")) -> None:
    """The even rounds' and the odd rounds' figures, and the median over neighbouring pairs of
    odd p99 / even p99 (target <= 1.25)."""
    ratios_wake, ratios_compute = [], []
    for k in range(1, len(rounds), 2):  # each loaded round against the idle round before it
        idle, loaded = rounds[k - 1], rounds[k]
        ratios_wake.append(np.percentile(loaded.wake_us, 99) / np.percentile(idle.wake_us, 99))
        ratios_compute.append(np.percentile(loaded.compute_us, 99) / np.percentile(idle.compute_us, 99))
    for name, parity in zip(names, (0, 1)):
        wake = np.concatenate([r.wake_us for r in rounds[parity::2]])
        compute = np.concatenate([r.compute_us for r in rounds[parity::2]])
        print(f"{name}: wake p50 {np.percentile(wake, 50):.1f} p99 {np.percentile(wake, 99):.1f} max {wake.max():.1f} us; "
              f"compute p50 {np.percentile(compute, 50):.1f} p99 {np.percentile(compute, 99):.1f} us; "
              f"{sum(r.overruns for r in rounds[parity::2])} overruns")
    print(f"median of {len(ratios_wake)} per-round ratios {names[1].strip()}/{names[0].strip()}: wake p99 "
          f"{np.median(ratios_wake):.2f} (range {min(ratios_wake):.2f}-{max(ratios_wake):.2f}), compute p99 "
          f"{np.median(ratios_compute):.2f} (range {min(ratios_compute):.2f}-{max(ratios_compute):.2f}); target <= 1.25")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=20, help="rounds, alternately idle and loaded (even)")
    parser.add_argument("--round-seconds", type=float, default=3.0)
    parser.add_argument("--load", choices=["bus", "subscriber", "requests", "burner"], default="bus",
                        help="what loads the loaded rounds: a Zenoh client subscribing and flooding requests "
                        "(default), one of the two, or a CPU burner (the machine's floor)")
    parser.add_argument("--role", choices=["daemon", "bus", "subscriber", "requests", "burner"], default="daemon",
                        help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--start-at", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role in ("bus", "subscriber", "requests"):
        load(args.endpoint, args.start_at, args.rounds, args.round_seconds,
             subscribe=args.role != "requests", ask=args.role != "subscriber")
        return
    if args.role == "burner":
        burn(args.start_at, args.rounds, args.round_seconds)
        return
    warnings.simplefilter("ignore", ModelWarning)
    with loop_with_bus(RtConfig()) as (loop, endpoint, report):
        start_at = time.monotonic() + 3.0  # time for the load process to connect
        loader = subprocess.Popen(
            [sys.executable, __file__, "--role", args.load, "--endpoint", endpoint,
             "--start-at", str(start_at),
             "--rounds", str(args.rounds), "--round-seconds", str(args.round_seconds)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"},
        )
        rounds: list[Round] = []
        try:
            for k in range(args.rounds):
                begin = start_at + k * args.round_seconds
                time.sleep(max(0.0, begin + SETTLE_S - time.monotonic()))
                first, before = loop.stats.cycles, loop.stats.overruns
                time.sleep(max(0.0, begin + args.round_seconds - time.monotonic()))
                rounds.append(measured_round(loop, first, before))
            out, err = loader.communicate(timeout=60)
        finally:
            if loader.poll() is None:
                loader.kill()
                loader.communicate()
    if loader.returncode != 0:
        sys.exit(f"load process failed: {err}")
    seen = json.loads(out.strip().splitlines()[-1])
    print(f"loop at 1 kHz on the simulated rig, bus on {endpoint}; loaded rounds: {args.load}; "
          f"kernel {os.uname().release}, {os.cpu_count()} cpus")
    print(report.summary())
    print_interleaved(rounds)
    if args.load == "burner":
        return
    loaded_s = args.rounds // 2 * args.round_seconds
    if args.load != "requests":
        print(f"telemetry over {loaded_s:g} s of loaded rounds: {seen['received']} samples received, {seen['lost']} lost "
              f"(bus side: {seen['bus']['telemetry_lost']} overwritten before publishing, {seen['bus']['publish_errors']} errors)")
    if seen["gain_requests"]:
        rtt = (f"p50 {seen['rtt_p50_ms']:.2f} ms, p99 {seen['rtt_p99_ms']:.2f} ms" if seen["gain_replies"] else "-")
        print(f"gain requests: {seen['gain_replies']}/{seen['gain_requests']} answered; request -> reply (applied) "
              f"{rtt}; {seen['status_queries']} status queries")

if __name__ == "__main__":
    main()
