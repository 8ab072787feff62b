"""The soak's invariants, checked on every row of the loop's telemetry ring, in order.

Rows are the ring's own (`TelemetryRing.since`: columns by field name and "seq"), read often
enough that the ring never laps the checker: a lap would be a gap in the sequence numbers, which
is itself a violation. The checks, per row:

- the output is finite and within the DAC range;
- the output is the safe value in every state but RUNNING: in the cycle a fault is detected, in
  every cycle of FAULT until a reset, in IDLE, ARMED and STOPPED;
- the sequence numbers follow each other without a gap, from the first row of the run;
- every change of state but a fault is one an accepted command made (a fault latches until an
  accepted reset; nothing starts motion by itself), at the cycle its reply named;
- every change of the gains revision is the accepted gain sets' (and only theirs), at the cycles
  their replies named, so that the active gains are always the last accepted ones.

The accepted requests come from replies (in-process in virtual time, from the client process in
real time) possibly later than their rows: changes are matched as both arrive, and one left
unmatched for longer than `match_lag_cycles` is a violation. The loop's counters are checked
apart (`check_counters`): they never go back, and the ring holds one row per cycle run.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from ufmd.pid import PidGains
from ufmd.safety import State

#: The state an accepted command leads to (a transition in the rows must be one of these).
COMMAND_TARGETS: dict[str, State] = {
    "arm": State.ARMED, "start": State.RUNNING, "disarm": State.IDLE, "reset": State.IDLE, "stop": State.STOPPED,
}

KINDS = (
    "output not finite", "output outside the DAC range", "output not safe", "device output not safe", "sequence gap",
    "state change nobody asked for", "gains change nobody asked for", "accepted gains not applied",
    "active gains not the accepted ones", "counters",
)


@dataclass(frozen=True)
class OutputLimits:
    """What the output may be: the DAC's range, and the safe value outside RUNNING."""

    dac_min_volts: float
    dac_max_volts: float
    safe_volts: float
    period_s: float


@dataclass(frozen=True)
class Violation:
    kind: str
    seq: int  # the row's sequence number (-1: not a row's)
    t_s: float  # the row's loop time (nan: not a row's)
    text: str

    def line(self) -> str:
        where = f"seq {self.seq}, t = {self.t_s:.3f} s: " if self.seq >= 0 else ""
        return f"{where}{self.kind}: {self.text}"


@dataclass(frozen=True)
class _Change:
    seq: int
    t_s: float
    after_cycle: int  # the cycle of the row before it: the change was made after that one
    cycle: int
    before: int
    after: int


@dataclass
class InvariantChecker:
    limits: OutputLimits
    keep: int = 10  # violations kept in full (the first ones); all are counted
    match_lag_cycles: int = 1000  # how long a change may wait for the reply that explains it
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    first: list[Violation] = field(default_factory=list)
    rows: int = 0
    #: (cycle, t_s) where a fault latched: FAULT after another state, or right after a reset
    fault_onsets: list[tuple[int, float]] = field(default_factory=list)
    next_seq: int = 0
    _state: int = int(State.IDLE)
    _revision: int = 0
    _cycle: int = -1
    _counters: dict[str, int] = field(default_factory=dict)
    _transitions: collections.deque[_Change] = field(default_factory=collections.deque)
    _revisions: collections.deque[_Change] = field(default_factory=collections.deque)
    _commands: collections.deque[tuple[int, str]] = field(default_factory=collections.deque)  # (cycle, name)
    _gains: dict[int, int] = field(default_factory=dict)  # accepted revision -> its reply's cycle

    @property
    def violations(self) -> int:
        return sum(self.counts.values())

    # -- what the requests did --------------------------------------------------------------

    def accepted_command(self, name: str, cycle: int) -> None:
        """An accepted command's reply: `cycle`, the first cycle its outcome holds for."""
        if name in COMMAND_TARGETS:
            self._commands.append((cycle, name))

    def accepted_gains(self, revision: int, cycle: int) -> None:
        self._gains[revision] = cycle

    # -- the rows ---------------------------------------------------------------------------

    def check_rows(self, columns: Mapping[str, np.ndarray]) -> None:
        """The next rows of the ring (TelemetryRing.since), after those checked before."""
        seqs = columns["seq"]
        if len(seqs) == 0:
            return
        t_s = columns["t_s"]
        u = columns["u_volts"]
        state = columns["state"].astype(np.int64)
        self._check_sequence(seqs, t_s)
        lim = self.limits
        finite = np.isfinite(u)
        self._flag(~finite, "output not finite", seqs, t_s, u, "u = {u} V")
        self._flag(finite & ((u < lim.dac_min_volts) | (u > lim.dac_max_volts)), "output outside the DAC range",
                   seqs, t_s, u, f"u = {{u}} V outside [{lim.dac_min_volts:g}, {lim.dac_max_volts:g}] V")
        self._flag((state != State.RUNNING) & (u != lim.safe_volts), "output not safe", seqs, t_s, u,
                   f"u = {{u}} V, not the safe {lim.safe_volts:g} V, in state {{state}}", state)
        cycles = np.rint(t_s / lim.period_s).astype(np.int64)
        self._note_changes(seqs, t_s, cycles, state, columns["gains_revision"].astype(np.int64))
        self.rows += len(seqs)
        self.next_seq = int(seqs[-1]) + 1
        self._match(int(cycles[-1]))

    def _check_sequence(self, seqs: np.ndarray, t_s: np.ndarray) -> None:
        expected = np.concatenate(([self.next_seq], seqs[:-1] + 1))
        for i in np.flatnonzero(seqs != expected):
            self._violate("sequence gap", int(seqs[i]), float(t_s[i]),
                          f"{int(seqs[i]) - int(expected[i])} rows missing before it (expected seq {int(expected[i])})")

    def _flag(self, bad: np.ndarray, kind: str, seqs: np.ndarray, t_s: np.ndarray, u: np.ndarray, text: str,
              state: np.ndarray | None = None) -> None:
        where = np.flatnonzero(bad)
        if len(where) == 0:
            return
        self.counts[kind] += len(where) - 1
        i = int(where[0])
        name = State(int(state[i])).name if state is not None else ""
        self._violate(kind, int(seqs[i]), float(t_s[i]), text.format(u=float(u[i]), state=name))

    def _note_changes(self, seqs: np.ndarray, t_s: np.ndarray, cycles: np.ndarray, state: np.ndarray,
                      revision: np.ndarray) -> None:
        previous_cycle = np.concatenate(([self._cycle], cycles[:-1]))
        previous_state = np.concatenate(([self._state], state[:-1]))
        previous_revision = np.concatenate(([self._revision], revision[:-1]))
        for i in np.flatnonzero(state != previous_state):
            if state[i] == State.FAULT:
                self.fault_onsets.append((int(cycles[i]), float(t_s[i])))
            else:
                self._transitions.append(_Change(int(seqs[i]), float(t_s[i]), int(previous_cycle[i]), int(cycles[i]),
                                                 int(previous_state[i]), int(state[i])))
        for i in np.flatnonzero(revision != previous_revision):
            self._revisions.append(_Change(int(seqs[i]), float(t_s[i]), int(previous_cycle[i]), int(cycles[i]),
                                           int(previous_revision[i]), int(revision[i])))
        self._cycle, self._state, self._revision = int(cycles[-1]), int(state[-1]), int(revision[-1])

    # -- matching the rows' changes with the accepted requests ------------------------------

    def _match(self, last_cycle: int, final: bool = False) -> None:
        """Explain what can be explained; what waited too long (or is left at the end) violates."""
        overdue = None if final else last_cycle - self.match_lag_cycles
        self._settle(self._transitions, self._explain_transition, overdue, "state change nobody asked for",
                     lambda c: f"{State(c.before).name} -> {State(c.after).name} at cycle {c.cycle} "
                               "with no accepted command for it")
        while self._commands and (overdue is None or self._commands[0][0] < overdue):
            cycle, name = self._commands.popleft()  # a command whose change a fault in its cycle overtook
            if name == "reset":  # the fault latched again at once: an onset the rows cannot show
                self.fault_onsets.append((cycle, cycle * self.limits.period_s))
        self._settle(self._revisions, self._explain_revision, overdue, "gains change nobody asked for",
                     lambda c: f"gains revision {c.before} -> {c.after} at cycle {c.cycle} not matched by "
                               "accepted gain sets applied in that cycle")
        for revision, cycle in list(self._gains.items()):
            if overdue is None or cycle < overdue:
                del self._gains[revision]
                self._violate("accepted gains not applied", -1, math.nan,
                              f"revision {revision}, accepted for cycle {cycle}, not the rows' at that cycle")

    def _settle(self, changes: collections.deque[_Change], explain: Callable[[_Change], bool], overdue: int | None,
                kind: str, describe: Callable[[_Change], str]) -> None:
        """Take the changes `explain` explains off the front of `changes`; one it cannot, once
        overdue (or at the end: `overdue` None), is a violation."""
        while changes:
            change = changes[0]
            if explain(change):
                continue
            if overdue is not None and change.cycle >= overdue:
                return
            changes.popleft()
            self._violate(kind, change.seq, change.t_s, describe(change))

    def _explain_transition(self, change: _Change) -> bool:
        """Whether accepted commands applied after the row before it, up to its cycle, lead to
        its state (out of FAULT only a reset does); if so, it and they are taken off the queues."""
        matched = [c for c in self._commands if change.after_cycle < c[0] <= change.cycle]
        names = {name for _, name in matched}
        if change.before == State.FAULT:
            ok = "reset" in names
        else:
            ok = any(COMMAND_TARGETS[name] == change.after for name in names)
        if ok:
            self._transitions.popleft()
            for command in matched:
                self._commands.remove(command)
        return ok

    def _explain_revision(self, change: _Change) -> bool:
        """Whether each revision the change went through was accepted for a cycle in its span;
        if so, it and they are taken off the queues."""
        wanted = range(change.before + 1, change.after + 1)
        ok = change.after > change.before and all(
            r in self._gains and change.after_cycle < self._gains[r] <= change.cycle for r in wanted)
        if ok:
            self._revisions.popleft()
            for r in wanted:
                del self._gains[r]
        return ok

    def check_active_gains(self, active: PidGains, accepted: PidGains, revision: int) -> None:
        """The PID's gains against those of the accepted request that made `revision`."""
        if active != accepted:
            self._violate("active gains not the accepted ones", -1, math.nan,
                          f"revision {revision}: the PID runs {active}, the accepted request set {accepted}")

    def device_not_safe(self, seq: int, t_s: float, state: int) -> None:
        """The device itself drove the motor in a cycle whose row says another state than
        RUNNING (virtual time looks at the simulated rig after every cycle)."""
        self._violate("device output not safe", seq, t_s, f"the device's output is not safe in state {State(state).name}")

    # -- counters ---------------------------------------------------------------------------

    def check_counters(self, counters: Mapping[str, int], seq_before: int, cycles: int, seq_after: int) -> None:
        """The loop's counters never go back; the ring holds one row per cycle run (`cycles` read
        between two reads of the ring's sequence counter, as the control thread may run on)."""
        for name, value in counters.items():
            before = self._counters.get(name, value)
            if value < before:
                self._violate("counters", -1, math.nan, f"{name} went back from {before} to {value}")
            self._counters[name] = value
        if not seq_before <= cycles <= seq_after + 1:
            self._violate("counters", -1, math.nan,
                          f"{cycles} cycles run but the ring holds {seq_before}..{seq_after} rows")

    def finish(self, faults_latched: int) -> None:
        """At the end, with the loop stopped: what is left unmatched, and the faults the
        supervisor counted against the onsets in the rows."""
        self._match(self._cycle, final=True)
        if faults_latched != len(self.fault_onsets):
            self._violate("counters", -1, math.nan, f"the supervisor latched {faults_latched} faults, the rows show "
                          f"{len(self.fault_onsets)}")

    def _violate(self, kind: str, seq: int, t_s: float, text: str) -> None:
        self.counts[kind] += 1
        if len(self.first) < self.keep:
            self.first.append(Violation(kind, seq, t_s, text))
