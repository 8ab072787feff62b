"""The real-time soak: the daemon itself (ufmd.daemon.run: its control thread with its real-time
set-up and memory locking, its bus process, its state directory and I/O thread) on the simulated
rig for `--duration` seconds, with the clients in a process of their own (ufmd.soak.clients).

This process is the daemon's control process: the checks run in its main thread at each status
interval (RunOptions.watch), where they read the telemetry ring (as the bus process does, behind
the control thread's back), inject and clear faults on the simulated rig, take the accepted
requests the client process reports, and sample this process's resident memory.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import random
import subprocess
import sys
import tempfile
import time
from typing import Any

from ufmd.bus_config import free_loopback_endpoint
from ufmd.config import Config
from ufmd.daemon import RunOptions, System, run
from ufmd.pid import PidGains
from ufmd.safety import State
from ufmd.soak.invariants import InvariantChecker
from ufmd.soak.report import MemorySamples, Report, RequestTally
from ufmd.soak.scenario import FAULT_KINDS, FaultDriver, tally_faults
from ufmd.soak.virtual import check_ring, loop_figures, output_limits, soak_config

log = logging.getLogger("ufmd.soak")

STATUS_INTERVAL_S = 0.1  # how often the checks run (the daemon's status interval)
MEMORY_EVERY_S = 1.0
FAULT_EVERY_S = (10.0, 30.0)  # loop time between two injections
CLIENTS_END_S = 2.0  # the clients end this long before the loop, which must apply what they sent
CLIENTS_EXIT_S = 15.0
#: Too short for the checks' interval to switch off within the miss budget: virtual time only.
REAL_TIME_KINDS = tuple(k for k in FAULT_KINDS if k.name != "read-timeout-short")


class Watch:
    """RunOptions.watch: called on the daemon's main thread while the loop runs, and once after."""

    def __init__(self, seed: int, endpoint: str, duration_s: float,
                 fault_every_s: tuple[float, float] = FAULT_EVERY_S) -> None:
        self.seed = seed
        self.fault_every_s = fault_every_s
        self.endpoint = endpoint
        self.duration_s = duration_s
        self.rng = random.Random(seed)
        self.tally = RequestTally()
        self.system: System | None = None
        self.checker: InvariantChecker | None = None
        self.driver: FaultDriver | None = None
        self.memory: MemorySamples | None = None
        self.clients: subprocess.Popen[bytes] | None = None
        self.summary: dict[str, Any] = {}
        self._pending = b""
        self._next_fault_s = 0.0
        self._next_memory = 0.0
        self.major_faults = 0
        self._last_gains: tuple[int, PidGains] = (0, PidGains(0, 0, 0))  # the last accepted set: revision, gains

    def __call__(self, system: System) -> None:
        if self.system is None:
            self._start(system)
        loop = system.loop
        assert self.checker is not None and self.driver is not None and self.memory is not None
        self.read_clients()
        check_ring(loop, self.checker)
        self._fault(loop.cycle_index, loop.supervisor.state, loop.timebase.now_s)
        if time.monotonic() >= self._next_memory:
            self._next_memory = time.monotonic() + MEMORY_EVERY_S
            self.memory.sample(loop.timebase.now_s)
        self.major_faults = self.memory.major_faults_since_start()  # the last call's: before the teardown

    def _start(self, system: System) -> None:
        """At the first call: the loop runs under its real-time set-up (memory locked), the bus
        serves; from now on a major page fault counts."""
        self.system = system
        self.checker = InvariantChecker(output_limits(system), match_lag_cycles=round(10.0 / system.loop.period_s))
        self.driver = FaultDriver(system.hal.faults, self.rng, system.loop.period_s)  # type: ignore[attr-defined]
        self.memory = MemorySamples()
        self._last_gains = (0, system.config.gains)  # revision 0: the gains the daemon started with
        self._next_fault_s = self.rng.uniform(*self.fault_every_s)
        bounds = dataclasses.asdict(system.config.gain_bounds)
        loop_end = time.monotonic() - system.loop.timebase.now_s + self.duration_s  # CLOCK_MONOTONIC: system-wide
        self.clients = subprocess.Popen(
            [sys.executable, "-m", "ufmd.soak.clients", "--connect", self.endpoint,
             "--prefix", system.config.bus.key_prefix, "--seed", str(self.seed),
             "--until", repr(loop_end - CLIENTS_END_S), "--bounds", json.dumps(bounds)],
            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
        assert self.clients.stdout is not None
        os.set_blocking(self.clients.stdout.fileno(), False)

    def _fault(self, cycle: int, state: State, now_s: float) -> None:
        driver = self.driver
        assert driver is not None
        driver.step(cycle, state)
        if driver.active is None and state is State.RUNNING and now_s >= self._next_fault_s:
            kinds = [k for k in REAL_TIME_KINDS if state in k.states]
            driver.inject(self.rng.choice(kinds), cycle)
            self._next_fault_s = now_s + self.rng.uniform(*self.fault_every_s)

    def read_clients(self) -> None:
        """The lines the client process has written so far."""
        clients = self.clients
        if clients is None or clients.stdout is None:
            return
        while True:
            try:
                chunk = os.read(clients.stdout.fileno(), 1 << 16)
            except BlockingIOError:
                return
            if not chunk:
                return
            self._take(chunk)

    def _take(self, chunk: bytes) -> None:
        self._pending += chunk
        *lines, self._pending = self._pending.split(b"\n")
        for line in lines:
            self._line(json.loads(line))

    def _line(self, line: dict[str, Any]) -> None:
        assert self.checker is not None
        if "summary" in line:
            self.summary = line["summary"]
        elif line["accepted"] == "gains":
            self.checker.accepted_gains(line["revision"], line["cycle"])
            if line["revision"] > self._last_gains[0]:
                self._last_gains = (line["revision"], PidGains(**line["gains"]))
        else:
            self.checker.accepted_command(line["accepted"], line["cycle"])

    def finish(self) -> None:
        """The loop has ended: the client process's last lines, then the last checks."""
        clients = self.clients
        if clients is not None:
            try:
                clients.wait(CLIENTS_EXIT_S)
            except subprocess.TimeoutExpired:
                log.error("the soak's client process did not end within %g s; killing it", CLIENTS_EXIT_S)
                clients.kill()
                clients.wait()
            assert clients.stdout is not None
            os.set_blocking(clients.stdout.fileno(), True)
            self._take(clients.stdout.read())
            clients.stdout.close()
        if self.system is not None and self.checker is not None:
            loop = self.system.loop
            check_ring(loop, self.checker)
            self.checker.finish(loop.supervisor.fault_count)
            revision, gains = self._last_gains
            if revision == loop.gains_revision:  # else finish() has said which revision went unmatched
                self.checker.check_active_gains(loop.pid.gains, gains, revision)
        if "requests" in self.summary:
            self.tally.merge(self.summary["requests"])
        elif clients is not None:
            self.tally.unanswered += 1  # nothing came back: say so in the verdict
            self.summary.setdefault("errors", []).append(f"the client process ended with status {clients.returncode} "
                                                         "and no summary")


def real_time_config(config: Config, endpoint: str, state_dir: str) -> Config:
    """The daemon's configuration for a soak: on the simulated rig, its bus on `endpoint`, its
    state in `state_dir`, IDLE at start (the client arms and starts it), checked every
    STATUS_INTERVAL_S."""
    config = soak_config(config)
    return dataclasses.replace(
        config,
        bus=dataclasses.replace(config.bus, enabled=True, listen=(endpoint,), zenoh_config="", operator_socket="",
                                operator_group=""),
        daemon=dataclasses.replace(config.daemon, state_dir=state_dir, autostart=False,
                                   status_interval_s=STATUS_INTERVAL_S),
    )


def run_real_time(config: Config, seed: int, duration_s: float, endpoint: str = "",
                  fault_every_s: tuple[float, float] = FAULT_EVERY_S) -> Report:
    """Soak the daemon itself for `duration_s` (its bus on `endpoint`, by default a free loopback
    port), a fault injected every `fault_every_s` (a range) of loop time while it runs."""
    endpoint = endpoint or free_loopback_endpoint()
    watch = Watch(seed, endpoint, duration_s, fault_every_s)
    with tempfile.TemporaryDirectory(prefix="ufmd-soak-") as state_dir, open(os.devnull, "w") as status_lines:
        started = time.monotonic()
        try:
            run(real_time_config(config, endpoint, state_dir), RunOptions(duration_s=duration_s, watch=watch),
                status_lines)
        finally:
            watch.finish()
        wall_s = time.monotonic() - started
    system, checker, driver, memory = watch.system, watch.checker, watch.driver, watch.memory
    if system is None or checker is None or driver is None or memory is None:
        raise RuntimeError("the daemon ended before its loop ran")
    loop = system.loop
    faults = tally_faults(driver.injections, checker.fault_onsets, driver.grace_cycles, loop.cycle_index)
    summary = watch.summary
    notes = (system.rt_report.summary(),
             f"clients: {summary.get('visits', 0)} visits (attach, status, leave); "
             + ("; ".join(summary.get("errors", [])) or "no client errors"))
    telemetry = tuple(summary["telemetry"]) if "telemetry" in summary else None
    return Report("real time", seed, loop_figures(loop, wall_s), checker, faults, watch.tally,
                  memory.slope_mib_per_h(), memory.resident[max(0, memory.count - 1)] / (1 << 20), watch.major_faults,
                  telemetry, notes)  # type: ignore[arg-type]
