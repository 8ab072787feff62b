"""The fault matrix: every fault kind the rig, the links and the supervisor know, in every state,
on the simulated rig and on both emulated boards, each cell held to what the README ("Faults,
misses and restarts") promises. The cells write docs/fault-matrix.md (`fault_matrix.COMMAND`),
and the last test checks that the committed table holds every row of the run.

Every cell runs the daemon's own loop (ufmd.daemon.build_system) in virtual time, stepped cycle
by cycle, on the simulated rig or on an emulated board in lockstep with its driver, in this
process: the serial board on a pty, the CAN node on python-can's virtual bus. `-k "sim or
committed"` runs the simulated rig's cells alone (no pty, no thread).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Mapping

import pytest

from conditions import wait_until
from e2e import emulated_device
from fault_matrix import COMMAND, Matrix, RowHead
from hal_sim.device_link import DeviceLink
from hal_sim.faults import FaultInjector
from hal_sim.link_faults import ALL
from rig import run_cycles, sim_system
from ufmd.config import Config
from ufmd.daemon import NOT_RECORDED, System, build_system, status_snapshot
from ufmd.inbox import Arm, Command, Reset, SetGains, SetReference, Start
from ufmd.loop import ControlLoop, LoopEvent
from ufmd.pid import PidGains
from ufmd.reference import step
from ufmd.safety import SafetyConfig, State

DOC = Path(__file__).resolve().parent.parent / "docs" / "fault-matrix.md"
PERIOD_S = Config().loop.period_s
SAFETY = SafetyConfig()
#: Cycles without a sample in a row that fault: `max_miss_gap_s` at 100 Hz.
GAP = round(SAFETY.max_miss_gap_s / PERIOD_S)
#: Cycles until a miss every other cycle exceeds a window's share (25 % of 100 cycles).
WINDOW = 2 * (int(SAFETY.max_miss_fraction * SAFETY.miss_window_s / PERIOD_S) + 1)
RUN_IN_CYCLES = 105  # RUNNING: just after the bang-bang reference's first step, driving hard
AFTER_CYCLES = 10  # cycles checked after the detection, the fault still present
STALL_S = 0.25  # a host stalled beyond `max_late_s`
#: The drivers' deadlines: far above this machine's stalls, so that only the injected faults fault.
LINK = {"exchange_timeout_s": 0.5, "watchdog_s": 1.0}
SHORT_WATCHDOG_S = 0.3  # for the rows that wait for a board's watchdog
BACKENDS = ("sim", "serial", "can")
AT_REST = ("IDLE", "ARMED")
IN_FLIGHT = "RUNNING, gains and reference in flight"
STATES = (*AT_REST, "RUNNING", IN_FLIGHT)


# -- what a cell runs on ------------------------------------------------------------------------


@dataclass
class Target:
    """The daemon's system on one backend, and where its faults are injected."""

    system: System
    rig: FaultInjector  # the simulated rig's faults: the sim HAL's own, or those of the board's rig
    device: DeviceLink | None = None  # the emulated board (its link's faults, its own output)

    @property
    def loop(self) -> ControlLoop:
        return self.system.loop

    def output_is_safe(self) -> bool:
        """The output as the rig's motor sees it (the board's, behind its link)."""
        return self.device.daq.output_is_safe if self.device else self.system.hal.output_is_safe

    def settle(self) -> None:
        """Wait until a board has applied the host's last output frame, so that a fault injected
        now begins with the next cycle, not with a frame still on its way."""
        if self.device is not None:
            wait_until(lambda: self.device.daq.last_output_seq == self.system.hal._output_seq, 2.0,
                       "the board has applied the last output frame")

    def clear(self) -> None:
        self.rig.clear()
        vars(self.system.hal).pop("read", None)  # a slowed read (overruns, a stall)
        if self.device is not None:
            self.device.faults.clear()


@contextlib.contextmanager
def target(backend: str, link: Mapping[str, object]) -> Iterator[Target]:
    if backend == "sim":
        system = sim_system(running=False)
        try:
            yield Target(system, system.hal.faults)
        finally:
            system.hal.close()
        return
    device_cm, config_for = emulated_device(backend, link)
    with device_cm as device:
        system = build_system(config_for(device), virtual_time=True)
        system.hal.open()
        try:
            yield Target(system, device.daq.rig.faults, device)
        finally:
            system.hal.close()


# -- the fault kinds ----------------------------------------------------------------------------

Inject = Callable[[Target], None]


def rig_fault(method: str, *args: object) -> Inject:
    return lambda t: getattr(t.rig, method)(*args)


def link_fault(method: str, *args: object) -> Inject:
    return lambda t: getattr(t.device.faults, method)(*args)


def close_the_sim(t: Target) -> None:
    t.system.hal.close()  # its reads raise HalDisconnected, as a device that is gone


def leave(t: Target) -> None:
    t.device.faults.disconnect()
    wait_until(lambda: t.device.left, 2.0, "the board has left its link")


def lose_power(t: Target) -> None:
    t.device.faults.lose_power()
    wait_until(lambda: not t.device.daq.configured, 2.0, "the board has lost its handshake")


def fall_silent(t: Target) -> None:
    """The host sends nothing (no cycle runs) until the board's watchdog trips."""
    wait_until(lambda: t.device.daq.watchdog_trips == 1, 5.0, "the board's watchdog tripped")


def slow_cycles(t: Target) -> None:
    """Every read takes 1.5 periods of the virtual clock: every cycle ends past the next deadline."""
    read, clock, period_ns = t.system.hal.read, t.system.clock, t.loop.period_ns

    def slow(cycle_t_s: float):
        clock.advance(period_ns * 3 // 2)
        return read(cycle_t_s)

    t.system.hal.read = slow


def stall_once(t: Target) -> None:
    """The next read takes STALL_S of the virtual clock: the wake after it comes that late."""
    read, clock = t.system.hal.read, t.system.clock
    stalled: list[bool] = []

    def stalling(cycle_t_s: float):
        if not stalled:
            stalled.append(True)
            clock.advance(round(STALL_S * 1e9))
        return read(cycle_t_s)

    t.system.hal.read = stalling


@dataclass(frozen=True)
class On:
    """How one backend shows a fault kind."""

    inject: Inject
    reason: str  # words the latched reason holds
    within: int  # cycles with the fault until it latches, at most


@dataclass(frozen=True)
class Kind:
    id: str
    name: str
    budget: str  # where `within` comes from
    on: Mapping[str, On | str]  # backend → how it shows there, or why it cannot
    at_rest: str = ""  # why it is no fault in IDLE and ARMED ("": a fault in every state)
    at_rest_checked: bool = True  # whether the cells at rest check that it stays no fault
    every_cycle: bool = False  # injected again before every cycle (one event per injection)
    lost: bool = False  # the device is gone: `reset` is refused
    clocked: bool = False  # the fault is in the loop's timing: run on the virtual clock
    link: Mapping[str, object] = field(default_factory=dict)  # the drivers' settings for it


def everywhere(on: On) -> dict[str, On | str]:
    return dict.fromkeys(BACKENDS, on)


def on_boards(on: On, sim: On | str) -> dict[str, On | str]:
    """`on` on both boards; on the simulated rig, `sim` (or why it cannot have the kind)."""
    return {"sim": sim, "serial": on, "can": on}


NO_FRAMES = "n/a: the simulated rig is read in process, no frames"
NO_BOARD = "n/a: the simulated rig is in the host's process, no board"
MISSES_IN_A_ROW = f"`max_miss_gap_s` ({SAFETY.max_miss_gap_s:g} s): misses in a row"
NO_BUS = "n/a: no CAN controller on this link"

KINDS = (
    Kind("jump", "encoder jump (0.5 rad)", "the jump check, every sample",
         everywhere(On(rig_fault("encoder_jump", 0.5), "hub angle jumped", 1))),
    Kind("limit", "hub angle beyond its limits (2 rad of lost counts)", "the limit check, every sample",
         everywhere(On(rig_fault("encoder_jump", 2.0), "rad outside [-1.5, 1.5] rad", 1))),
    Kind("stuck", "encoder stuck",
         f"`stuck_s` ({SAFETY.stuck_s:g} s): readings unchanged while driving >= {SAFETY.stuck_min_volts:g} V",
         everywhere(On(rig_fault("stuck_encoder"), "encoder stuck", round(SAFETY.stuck_s / PERIOD_S))),
         at_rest="an arm at rest reads one angle; counted only while driving"),
    Kind("encoder-flag", "encoder fault (the device's flag)", "the device's status, every sample",
         everywhere(On(rig_fault("encoder_signal_lost"), "the device reports an encoder fault", 1))),
    Kind("accel-nan", "tip acceleration NaN",
         "the finiteness check, every sample; a board codes what it cannot measure as the end of its range",
         on_boards(On(rig_fault("accel_non_finite"), "accelerometer saturated", 1),
                   On(rig_fault("accel_non_finite"), "tip acceleration not finite", 1))),
    Kind("accel-saturated", "accelerometer saturated", "the range check, every sample",
         everywhere(On(rig_fault("accel_saturated"), "accelerometer saturated", 1))),
    Kind("stale", "stale sample (its time stands)",
         "`stale_cycles`; a hub in motion at once (no time for any motion)",
         everywhere(On(rig_fault("stale_samples"), "not advancing", SAFETY.stale_cycles))),
    Kind("dac", "DAC failure", "the write that fails; a board reports it in the next sample",
         on_boards(On(rig_fault("dac_write_failure"), "the device reports a DAC fault", 2),
                   On(rig_fault("dac_write_failure"), "HalWriteError: sim: DAC write failed", 1)),
         at_rest="nothing is written while the output is held safe"),
    Kind("timeout", "no reply (read timeout)",
         f"{MISSES_IN_A_ROW}; a board's deadline 50 ms here",
         on_boards(On(link_fault("drop_replies"), "HalTimeout", GAP),
                   On(rig_fault("read_timeout"), "HalTimeout", GAP)),
         link={"exchange_timeout_s": 0.05}),
    Kind("corrupt", "damaged reply (corrupt frame)", MISSES_IN_A_ROW,
         on_boards(On(link_fault("corrupt_replies", ALL), "HalCorruptFrame", GAP), NO_FRAMES)),
    Kind("gap", "lost output frames (sequence gap)",
         f"{GAP} misses in a row, or more than {SAFETY.max_miss_fraction:.0%} of a {SAFETY.miss_window_s:g} s window; "
         "the SAFE frames are lost too: the board's watchdog makes its output safe",
         on_boards(On(link_fault("drop_commands", ALL), "SequenceGap", WINDOW), NO_FRAMES)),
    Kind("disconnect", "device disconnected",
         f"at once: the next exchange (a board's watchdog, {SHORT_WATCHDOG_S:g} s here, makes its output safe)",
         on_boards(On(leave, "HalDisconnected", 1), On(close_the_sim, "HalDisconnected", 1)),
         lost=True, link={"watchdog_s": SHORT_WATCHDOG_S}),
    Kind("power", "board reset (its power lost for a moment)", "at once: the next sample says it has had no handshake",
         on_boards(On(lose_power, "it was reset", 1), NO_BOARD), lost=True),
    Kind("bus-error", "CAN bus error (an error frame every cycle)",
         MISSES_IN_A_ROW,
         {"sim": NO_BUS, "serial": NO_BUS, "can": On(link_fault("bus_error"), "BusError", GAP)},
         every_cycle=True),
    Kind("bus-off", "CAN bus-off", "at once: the next exchange",
         {"sim": NO_BUS, "serial": NO_BUS, "can": On(link_fault("bus_off"), "BusOff", 1)},
         lost=True),
    Kind("watchdog", f"device watchdog (the host silent past `watchdog_s`, {SHORT_WATCHDOG_S:g} s here)",
         "at once: the first sample after the trip",
         on_boards(On(fall_silent, "WatchdogTripped", 1),
                   "n/a: the simulated rig has no watchdog; a host that stalls is the late wake's check"),
         at_rest="the board's watchdog runs only while it drives", at_rest_checked=False,
         link={"watchdog_s": SHORT_WATCHDOG_S}),
    Kind("overruns", "overruns (every cycle 1.5 periods long)",
         "`max_consecutive_overruns` in a row; latched at the end of the last one, the output made safe there",
         everywhere(On(slow_cycles, "consecutive overruns (budget", SAFETY.max_consecutive_overruns)),
         clocked=True),
    Kind("late", f"late wake (the host stalled {STALL_S * 1e3:g} ms)",
         f"`max_late_s` ({SAFETY.max_late_s:g} s): latched at the wake, before the next read",
         everywhere(On(stall_once, f"ms late: no control for longer than {SAFETY.max_late_s * 1e3:g} ms", 1)),
         at_rest="counted (`late_wakes`): no control is lost while the output is held safe", clocked=True),
)


# -- the states ---------------------------------------------------------------------------------


def entering(state: str) -> list[Command]:
    return {"IDLE": [], "ARMED": [Arm()]}.get(state, [Arm(), Start()])


def in_flight(state: str) -> list[Command]:
    """Commands queued in the cycle the fault begins: a gain set and a reference change that keep
    the arm driven (the reference steps to where the bang-bang one stands)."""
    if state != IN_FLIGHT:
        return []
    return [SetGains(PidGains(kp=6.0, ki=5.0, kd=0.6)), SetReference(step(0.3, at_s=0.0))]


def enter(t: Target, state: str) -> None:
    loop = t.loop
    for command in entering(state):
        loop.inbox.put(command)
    loop.apply_inbox()
    run_cycles(loop, RUN_IN_CYCLES)
    for _ in range(RUN_IN_CYCLES):  # a sample lost by chance (a stall of this machine) counts for no budget
        if not loop.telemetry.since(loop.telemetry.seq - 1)["missed"][0]:
            break
        loop.cycle()
    expected = State.RUNNING if state not in AT_REST else State[state]
    assert loop.supervisor.state is expected, loop.supervisor.fault_reason
    if expected is State.RUNNING:
        assert abs(loop.last_u) >= SAFETY.stuck_min_volts


# -- one cell -----------------------------------------------------------------------------------


def drain(loop: ControlLoop) -> list[LoopEvent]:
    return loop.events.take()[0]


def drive(t: Target, kind: Kind, on: On, cycles: int) -> None:
    """Up to `cycles` cycles with the fault present, until it latches."""
    loop = t.loop
    if kind.clocked:  # on the clock's grid (a late wake skips slots), up to the wake after the last cycle
        last = loop.stats.cycles + cycles
        loop.run(t.system.clock, lambda: loop.supervisor.state is State.FAULT or loop.stats.cycles > last,
                 max_cycles=4 * cycles + 4)
        return
    for n in range(cycles):
        if n and kind.every_cycle:
            on.inject(t)
        loop.cycle()
        if loop.supervisor.state is State.FAULT:
            return


def rows_from(loop: ControlLoop, cycle: int) -> dict:
    """The telemetry ring's rows from the cycle `cycle` on."""
    rows = loop.telemetry.since(0)
    keep = rows["t_s"] > (cycle - 0.5) * loop.period_s
    return {name: column[keep] for name, column in rows.items()}


def check_no_fault(t: Target, kind: Kind, on: On) -> None:
    loop = t.loop
    state, late_wakes = loop.supervisor.state, loop.supervisor.late_wakes
    t.settle()
    on.inject(t)
    drive(t, kind, on, max(2 * on.within, 20))
    assert loop.supervisor.state is state, loop.supervisor.fault_reason
    assert t.output_is_safe()
    if kind.clocked:
        assert loop.supervisor.late_wakes > late_wakes


@dataclass(frozen=True)
class Latched:
    """A fault as it latched: its reason, the first cycle it holds for, and the cycles it took."""

    reason: str
    cycle: int
    detected_in: int


def latch(t: Target, kind: Kind, on: On, state: str, transitions: list) -> Latched:
    """Inject the fault (with the state's commands in flight) and drive until it latches: within
    its budget, with its reason, the rig's output safe at once."""
    loop = t.loop
    replies = [loop.inbox.put(command) for command in in_flight(state)]
    cycles_before = loop.stats.cycles
    t.settle()
    on.inject(t)
    drive(t, kind, on, on.within)
    sup = loop.supervisor
    assert sup.state is State.FAULT, f"not detected within {on.within} cycles: {sup.state.name}"
    fault_state, reason, cycle, cycles_at = transitions[0]
    assert fault_state is State.FAULT and reason == sup.fault_reason and on.reason in reason, reason
    assert 1 <= cycles_at - cycles_before <= on.within
    wait_until(t.output_is_safe, 3.0, "the rig's output is safe")
    assert all(reply.wait(0) for reply in replies)  # the commands in flight were answered
    return Latched(reason, cycle, cycles_at - cycles_before)


def check_safe_and_reported(t: Target, kind: Kind, on: On, latched: Latched, transitions: list) -> None:
    """The loop goes on, the fault still present: every row from the detecting cycle on is FAULT
    with the output safe; the reason is in the status, in the log (the loop's one fault event)
    and in the state message the bus publishes."""
    loop, safe_volts = t.loop, t.system.hal.info.safe_volts
    for _ in range(AFTER_CYCLES):
        if kind.every_cycle:
            on.inject(t)
        loop.cycle()
    rows = rows_from(loop, latched.cycle)
    assert len(rows["state"]) >= AFTER_CYCLES
    assert set(rows["state"]) == {State.FAULT} and set(rows["u_volts"]) == {safe_volts}
    assert t.output_is_safe()
    snapshot = status_snapshot(t.system, None, NOT_RECORDED, 1)
    assert (snapshot["state"], snapshot["fault"], snapshot["output_volts"]) == ("FAULT", latched.reason, safe_volts)
    assert snapshot["hal_lost"] is kind.lost
    assert [(e.cycle, e.text) for e in drain(loop) if e.kind == "fault"] == [(latched.cycle, latched.reason)]
    assert [(s, r) for s, r, _, _ in transitions] == [(State.FAULT, latched.reason)]


def check_reset(t: Target, kind: Kind, latched: Latched, transitions: list) -> None:
    """Reset, the fault gone: IDLE, from which arm and start run again; refused for a lost device."""
    loop, sup = t.loop, t.loop.supervisor
    t.clear()
    reply = loop.inbox.put(Reset())
    loop.cycle()
    if kind.lost:
        assert not reply.ok and "the device is disconnected" in reply.detail
        assert sup.state is State.FAULT and status_snapshot(t.system, None, NOT_RECORDED, 1)["fault"] == latched.reason
        return
    assert reply.ok and sup.state is State.IDLE and transitions[-1][:2] == (State.IDLE, "")
    loop.inbox.put(Arm())
    loop.inbox.put(Start())
    run_cycles(loop, AFTER_CYCLES)
    assert sup.state is State.RUNNING, sup.fault_reason
    assert status_snapshot(t.system, None, NOT_RECORDED, 1)["fault"] == ""


def check_fault(t: Target, kind: Kind, on: On, state: str) -> int:
    """The whole cell of a fault; the cycles it took to latch."""
    loop = t.loop
    drain(loop)
    transitions: list[tuple[State, str, int, int]] = []  # (state, reason, from cycle, cycles run by then)
    loop.on_transition = lambda s, reason, cycle: transitions.append((s, reason, cycle, loop.stats.cycles))
    latched = latch(t, kind, on, state, transitions)
    check_safe_and_reported(t, kind, on, latched, transitions)
    check_reset(t, kind, latched, transitions)
    return latched.detected_in


# -- the matrix ---------------------------------------------------------------------------------

LEGEND = f"""\
Each cell runs the daemon's own loop (`ufmd.daemon.build_system`) in virtual time at 100 Hz, with
the default `[safety]` budgets, on the simulated rig or on an emulated board in lockstep with its
driver, in process (`hal_sim/serial_device.py` on a pty, `hal_sim/can_device.py` on python-can's
virtual bus; the drivers' deadline 0.5 s and watchdog 1 s unless the row says otherwise). The
fault begins after {RUN_IN_CYCLES} cycles in the state (RUNNING: just after the bang-bang
reference's first step, driving at 1 V or more; in flight: a gain set and a reference change
queued in the cycle the fault begins).

- **✓ n**: latched in n cycles, within the row's (counted from the first cycle with the fault); from the
  detecting cycle on, every row of the telemetry ring says FAULT with the output at its safe 0 V
  ({AFTER_CYCLES} cycles on, the fault still present), and the rig's own output is safe (a board's,
  behind its link); the reason holds the row's words in the status snapshot (`fault`), in the
  loop's one fault event (`LoopEvent`, the log line) and in the state-change message the bus
  publishes; then, the fault cleared, `reset` does what the last column says.
- **no fault (checked)**: the kind is no fault at rest by design (the row says why), and the cell
  checks that it stays none for twice the row's cycles (20 at least).
- **n/a**: the backend cannot have the kind (the row says why), or the state cannot show it."""


def decided(kind: Kind, backend: str, state: str) -> bool:
    """Whether the definitions alone decide the cell (n/a): no test runs it."""
    return isinstance(kind.on[backend], str) or (state in AT_REST and bool(kind.at_rest) and not kind.at_rest_checked)


def cell_cases() -> list:
    cases = []
    for kind in KINDS:
        for backend in BACKENDS:
            for state in STATES:
                if decided(kind, backend, state):
                    continue
                cases.append(pytest.param(kind, backend, state, id=f"{backend}-{kind.id}-{state.split(',')[0]}"
                                          + ("-in-flight" if state == IN_FLIGHT else "")))
    return cases


def head(kind: Kind, backend: str) -> RowHead:
    on = kind.on[backend]
    if isinstance(on, str):
        return RowHead(kind.name, backend, "-", on, "-")
    reset = ("refused: `the device is disconnected`; restart the daemon" if kind.lost
             else "IDLE; arm and start run again")
    at_rest = f"; at rest no fault: {kind.at_rest}" if kind.at_rest else ""
    return RowHead(kind.name, backend, f"{on.within}: {kind.budget}{at_rest}", f"`{on.reason}`", reset)


def defined_matrix() -> Matrix:
    """The table, with the cells that the definitions decide already filled."""
    found = Matrix(STATES, [head(kind, backend) for kind in KINDS for backend in BACKENDS])
    for kind in KINDS:
        for backend in BACKENDS:
            for state in STATES:
                if decided(kind, backend, state):
                    found.record(kind.name, backend, state, "n/a")
    return found


@pytest.fixture(scope="module")
def matrix() -> Matrix:
    return defined_matrix()


@pytest.mark.parametrize("kind, backend, state", cell_cases())
def test_cell(matrix: Matrix, kind: Kind, backend: str, state: str) -> None:
    on = kind.on[backend]
    assert isinstance(on, On)
    with target(backend, {**LINK, **kind.link}) as t:
        enter(t, state)
        if state in AT_REST and kind.at_rest:
            check_no_fault(t, kind, on)
            text = "no fault (checked)"
        else:
            text = f"✓ {check_fault(t, kind, on, state)}"
    matrix.record(kind.name, backend, state, text)


def test_the_committed_table_holds_every_row_of_this_run(matrix: Matrix) -> None:
    """With UFMD_FAULT_MATRIX_OUT set, the whole run's table is written there first."""
    rows = matrix.complete_rows()
    if not rows:
        pytest.skip("no row of the matrix ran whole: run its cells with this test")
    out = os.environ.get("UFMD_FAULT_MATRIX_OUT")
    if out:
        assert matrix.complete, "the table is written from the whole matrix: run the whole file"
        Path(out).write_text(matrix.markdown(LEGEND), encoding="utf-8")
    committed = DOC.read_text(encoding="utf-8")
    missing = [row for row in rows if row not in committed.splitlines()]
    assert not missing, f"{DOC.name} lacks rows of this run; regenerate it: {COMMAND}\n" + "\n".join(missing)
    if matrix.complete:
        assert committed == matrix.markdown(LEGEND), f"{DOC.name} differs from this run; regenerate it: {COMMAND}"
