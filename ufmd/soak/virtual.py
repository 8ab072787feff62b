"""The virtual-time soak: the daemon's own composition (ufmd.daemon.build_system, its loop,
inbox, supervisor, telemetry ring and bus link) on the simulated rig, as fast as the code goes.

Requests take the path a bus process's take: judged by ufmd.messages as the bus judges them,
then sent as link messages over a real socket pair to the loop's BusLink (`ufmd.daemon.bus_link`),
which applies them at a cycle boundary and replies. Only the Zenoh session and the process
between are left out. The scenario (ufmd.soak.scenario) runs after every cycle, in the loop's
slack, on the same thread: an operator that sets gains and references, arms, starts, disarms
and resets, and injects faults; the invariants are checked on every row of the ring.
"""

from __future__ import annotations

import dataclasses
import itertools
import random
import time
from typing import Any, Callable, Iterator

from ufmd import messages
from ufmd.config import Config, HalConfig
from ufmd.daemon import System, bus_link, build_system
from ufmd.link import Link
from ufmd.loop import ControlLoop
from ufmd.messages import MessageError
from ufmd.pid import PidGains
from ufmd.safety import State
from ufmd.soak.invariants import InvariantChecker, OutputLimits
from ufmd.soak.report import LoopFigures, MemorySamples, Report, RequestTally, resident_bytes
from ufmd.soak.scenario import (
    REST_ANGLE_RAD,
    REST_DRIFT_RAD,
    FaultDriver,
    Request,
    command_request,
    gains_request,
    gains_reset_request,
    reference_request,
    tally_faults,
)

CHECK_EVERY = 4096  # cycles between two readings of the ring, at most: far fewer than it holds


def soak_config(config: Config) -> Config:
    """The configuration on the simulated rig, without its scheduled faults (the soak injects its
    own: one it did not inject would count as false)."""
    sim = {k: v for k, v in config.backend_tables.get("sim", {}).items() if k != "faults"}
    return dataclasses.replace(config, hal=HalConfig(backend="sim"), backend_tables={**config.backend_tables, "sim": sim})


def output_limits(system: System) -> OutputLimits:
    info = system.hal.info
    return OutputLimits(*info.dac_range_volts, info.safe_volts, system.loop.period_s)


def loop_counters(loop: ControlLoop) -> dict[str, int]:
    """The loop's counters that may only grow."""
    s, sup = loop.stats, loop.supervisor
    return {"cycles": s.cycles, "overruns": s.overruns, "missed_periods": s.missed_periods, "misses": sup.misses,
            "late_wakes": sup.late_wakes, "fault_count": sup.fault_count, "hal_errors": loop.hal_errors,
            "gains_revision": loop.gains_revision, "changes": loop.changes}


def check_ring(loop: ControlLoop, checker: InvariantChecker) -> None:
    """The rows since the last check, then the counters (the control thread may run on)."""
    ring = loop.telemetry
    seq_before = ring.seq
    checker.check_rows(ring.since(checker.next_seq))
    counters = loop_counters(loop)
    checker.check_counters(counters, seq_before, counters["cycles"], ring.seq)


def loop_figures(loop: ControlLoop, wall_s: float) -> LoopFigures:
    s, sup = loop.stats, loop.supervisor
    return LoopFigures(s.cycles, loop.timebase.now_s + loop.period_s, wall_s, s.overruns, s.missed_periods,
                       sup.misses, sup.late_wakes)


class InProcessBus:
    """The bus process's side of the link, in process: each request judged as the bus judges it
    (a rejection there never reaches the loop), the rest forwarded; the loop's replies tallied
    and the accepted ones handed to the checker."""

    def __init__(self, link: Link, config: Config, checker: InvariantChecker, tally: RequestTally) -> None:
        self.link = link
        self.config = config
        self.checker = checker
        self.tally = tally
        self._ids = itertools.count(1)
        self._waiting: dict[int, tuple[Request, dict[str, Any]]] = {}  # by id: the request, what was forwarded
        self.accepted_gains = config.gains  # those of the last accepted gain set (revision 0: the configured)

    @property
    def waiting(self) -> int:
        return len(self._waiting)

    def send(self, request: Request) -> None:
        try:
            forwarded = self._judge(request)
        except MessageError as exc:
            self.tally.add(request, False, str(exc))
            return
        request_id = next(self._ids)
        self._waiting[request_id] = (request, forwarded)
        if not self.link.send({"kind": "request", "id": request_id, **forwarded}):
            del self._waiting[request_id]
            self.tally.add(request, False, "the link is full")

    def _judge(self, request: Request) -> dict[str, Any]:
        """What the bus would forward for `request` (ufmd.bus: the same functions of ufmd.messages)."""
        message, _ = messages.decode(messages.encode(request.message, "msgpack"), self.config.bus.max_payload_bytes)
        if request.what == "gains":
            gains = messages.parse_gains_request(message, self.config.gain_bounds).gains
            return messages.gains_command(gains, "soak")
        if request.what == "gains-reset":
            gains = messages.parse_gains_reset(message, self.config.gains, self.config.gain_bounds).gains
            return messages.gains_command(gains, "soak", reset=True)
        arguments, _ = messages.parse_command_request(request.what, message)
        return messages.command_request(request.what, arguments)

    def poll(self) -> None:
        """Take the loop's replies (and drop its state messages: the rows say the same)."""
        message = self.link.receive_nowait()
        while message is not None:
            if message["kind"] == "reply":
                request, forwarded = self._waiting.pop(message["id"])
                self.tally.add(request, message["ok"], message["detail"])
                if message["ok"]:
                    if request.what.startswith("gains"):
                        self.checker.accepted_gains(message["gains_revision"], message["cycle"])
                        self.accepted_gains = PidGains(**forwarded["gains"])
                    else:
                        self.checker.accepted_command(request.what, message["cycle"])
            message = self.link.receive_nowait()


class VirtualSoak:
    """The scenario and the checks, run after every cycle in the loop's slack: the ring's rows
    every `check_every` cycles, and after every cycle the simulated rig's own output (the
    motor's, not what the loop says it wrote)."""

    def __init__(self, system: System, bus: InProcessBus, seed: int, end_cycle: int) -> None:
        self.system = system
        self.loop = system.loop
        self.hal = system.hal
        self.bus = bus
        self.rng = random.Random(seed)
        self.end_cycle = end_cycle
        self.driver = FaultDriver(system.hal.faults, self.rng, self.loop.period_s)  # type: ignore[attr-defined]
        self.memory = MemorySamples()
        self._operator = self._operate()
        self._wake_at = 0
        self.check_every = min(CHECK_EVERY, self.loop.telemetry.capacity // 4)
        self._next_check = self.check_every
        self._stopping = False

    def __call__(self) -> None:
        loop = self.loop
        cycle = loop.cycle_index
        row = loop.telemetry.row  # the cycle just run
        if row.state != State.RUNNING and not self.hal.output_is_safe:
            self.bus.checker.device_not_safe(loop.telemetry.seq - 1, row.t_s, row.state)
        if self.bus.waiting:
            self.bus.poll()
        if self.driver.active is not None:
            self.driver.step(cycle, loop.supervisor.state)
        if cycle >= self.end_cycle:
            if not self._stopping:
                self._stopping = True
                self._send(command_request("stop", loop.supervisor.state))
        elif cycle >= self._wake_at:
            self._wake_at = cycle + next(self._operator)
        if cycle >= self._next_check:
            self._next_check = cycle + self.check_every
            self.check()

    def check(self) -> None:
        self.bus.poll()
        self.loop.events.take()  # what the daemon's main thread would log
        check_ring(self.loop, self.bus.checker)
        self.bus.checker.check_active_gains(self.loop.pid.gains, self.bus.accepted_gains, self.loop.gains_revision)
        self.memory.sample(self.loop.timebase.now_s)

    # -- the operator ------------------------------------------------------------------------

    def _cycles(self, low_s: float, high_s: float) -> int:
        return max(2, round(self.rng.uniform(low_s, high_s) / self.loop.period_s))

    def _send(self, request: Request) -> None:
        self.bus.send(request)

    def _command(self, name: str) -> Iterator[int]:
        self._send(command_request(name, self.loop.supervisor.state))
        yield 2  # applied at the next cycle boundary, answered in its slack

    def _operate(self) -> Iterator[int]:
        """What the operator does, one activity after another; each `yield` waits that many cycles."""
        rng = self.rng
        activities: list[tuple[Callable[[], Iterator[int]], int]] = [
            (self._push_gains, 50), (self._push_bad_gains, 12), (self._reset_gains, 4), (self._change_reference, 8),
            (self._bad_reference, 4), (self._disarm_and_rearm, 6), (self._bad_transition, 4), (self._fault, 12),
        ]
        actions, weights = zip(*activities)
        while True:
            yield from self._recover()
            yield self._cycles(0.2, 5.0)
            yield from rng.choices(actions, weights)[0]()

    def _recover(self) -> Iterator[int]:
        """Back to RUNNING from wherever the last activity left the loop."""
        state = self.loop.supervisor.state
        if state is State.FAULT:
            yield from self._arm_at_rest()
            yield from self._command("reset")
            state = self.loop.supervisor.state
        if state is State.IDLE:
            yield from self._command("arm")
            state = self.loop.supervisor.state
        if state is State.ARMED:
            yield from self._command("start")

    def _arm_at_rest(self, most_s: float = 300.0) -> Iterator[int]:
        """Wait, as an operator would before a reset, until the arm is at rest near the middle of
        its range (ufmd.soak.scenario.REST_ANGLE_RAD says why)."""
        second = round(1.0 / self.loop.period_s)
        for _ in range(round(most_s)):
            before = self.loop.last_y
            yield second
            y = self.loop.last_y
            if abs(y) < REST_ANGLE_RAD and abs(y - before) < REST_DRIFT_RAD:
                return

    def _push_gains(self) -> Iterator[int]:
        self._send(gains_request(self.rng, self.system.config.gain_bounds, valid=True))
        yield 2

    def _push_bad_gains(self) -> Iterator[int]:
        self._send(gains_request(self.rng, self.system.config.gain_bounds, valid=False))
        yield 2

    def _reset_gains(self) -> Iterator[int]:
        self._send(gains_reset_request())
        yield 2

    def _change_reference(self) -> Iterator[int]:
        self._send(reference_request(self.rng, valid=True))
        yield 2

    def _bad_reference(self) -> Iterator[int]:
        self._send(reference_request(self.rng, valid=False))
        yield 2

    def _disarm_and_rearm(self) -> Iterator[int]:
        yield from self._command("disarm")
        yield self._cycles(0.5, 5.0)
        yield from self._command("arm")
        yield self._cycles(0.1, 2.0)
        yield from self._command("start")

    def _bad_transition(self) -> Iterator[int]:
        yield from self._command(self.rng.choice(("arm", "start", "reset")))  # none allowed in RUNNING

    def _fault(self) -> Iterator[int]:
        """A transient fault, in RUNNING or (a third of the time) in IDLE or ARMED; then a reset."""
        if self.rng.random() < 1 / 3:
            yield from self._command("disarm")
            if self.rng.random() < 0.5:
                yield from self._command("arm")
        kind = self.driver.choose(self.loop.supervisor.state)
        if kind is None:
            return
        self.driver.inject(kind, self.loop.cycle_index)
        while self.driver.active is not None:
            yield 1
        yield self._cycles(0.05, 1.0)  # the latched fault stays after the rig recovered


def run_virtual(config: Config, seed: int, duration_s: float) -> Report:
    """Soak the daemon's composition for `duration_s` of virtual time."""
    system = build_system(soak_config(config), virtual_time=True)
    loop = system.loop
    checker = InvariantChecker(output_limits(system))
    tally = RequestTally()
    peer, theirs = Link.pair()
    link = bus_link(system, None)
    link.attach(Link(theirs))
    end_cycle = round(duration_s / loop.period_s)
    soak = VirtualSoak(system, InProcessBus(peer, system.config, checker, tally), seed, end_cycle)
    system.hal.open()
    started = time.perf_counter()
    try:
        loop.run(system.clock, lambda: False, end_cycle + 10, in_slack=soak)
    finally:
        system.hal.close()
    wall_s = time.perf_counter() - started
    soak.check()
    checker.finish(loop.supervisor.fault_count)
    tally.unanswered = soak.bus.waiting
    peer.close()
    link.link.close()  # type: ignore[union-attr]
    faults = tally_faults(soak.driver.injections, checker.fault_onsets, soak.driver.grace_cycles, loop.cycle_index)
    return Report("virtual time", seed, loop_figures(loop, wall_s), checker, faults, tally,
                  soak.memory.slope_mib_per_h(), resident_bytes() / (1 << 20), soak.memory.major_faults_since_start())
