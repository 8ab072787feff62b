"""The fixed-period control cycle and its clocks.

Each period, in this order (docs/architecture.md, "The cycle"): wait for the absolute
deadline; read the HAL; let the supervisor check the sample; compute r(t) → PID → write (or the
safe output); record the cycle in the preallocated telemetry ring and statistics; apply what the
inbox holds.
Read-to-write is timed as the compute time, the first figure of merit.

Two clocks share one interface: `RealClock` sleeps with clock_nanosleep(CLOCK_MONOTONIC,
TIMER_ABSTIME) so that jitter never accumulates, and `VirtualClock` jumps straight to each
deadline so tests and soak runs go as fast as the code can. A late wake that has passed later
deadlines either skips them (the default: the next cycle keeps the grid) or catches up by running
them back to back; either way the missed periods are counted, and the PID's derivative starts
afresh after the gap instead of differencing across it.

An identification experiment (ufmd.excitation) is a sequence computed before it plays, which
the cycle indexes: open loop its value is the output, closed loop it is added to the PID's. It
ends after its last value (open loop, the loop then disarms: the output safe, IDLE), on a fault,
a disarm or a request.

A fault latches and the loop goes on: every cycle in FAULT reads the device (so the operator sees
the arm), keeps the output safe and records the cycle, until an explicit reset. A device that is
gone (HalDisconnected) is not touched again (`hal_lost`), and a reset is refused: reopening it
would zero its incremental encoder where the arm happens to stand, shifting every limit, so that
is a restart of the daemon, an operator's act, after which it comes up IDLE.
"""

from __future__ import annotations

import collections
import ctypes
import ctypes.util
import math
import os
import time
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from ufmd.hal import Hal, HalDisconnected, HalError, Sample
from ufmd.excitation import Excitation
from ufmd.inbox import Arm, Command, Disarm, Inbox, Reset, SetExperiment, SetGains, SetReference, Start, Stop
from ufmd.pid import NonFiniteInput, Pid
from ufmd.reference import ExperimentConfig, Reference
from ufmd.safety import State, Supervisor, TransitionError, output_violation, reference_violation
from ufmd.telemetry import TelemetryRing

OverrunPolicy = Literal["skip", "catch-up"]


# -- clocks ------------------------------------------------------------------------------------


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class RealClock:
    """CLOCK_MONOTONIC with absolute-deadline sleeps (the same clock as time.monotonic_ns)."""

    virtual = False

    def __init__(self) -> None:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        self._nanosleep = libc.clock_nanosleep
        self._nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
        self._nanosleep.restype = ctypes.c_int
        self._deadline = _Timespec()
        self._deadline_ref = ctypes.byref(self._deadline)
        self._clock_id = time.CLOCK_MONOTONIC
        self._abstime = 1  # TIMER_ABSTIME on Linux

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        self._deadline.tv_sec, self._deadline.tv_nsec = divmod(deadline_ns, 1_000_000_000)
        while True:
            rc = self._nanosleep(self._clock_id, self._abstime, self._deadline_ref, None)
            if rc != 4:  # EINTR: a signal arrived; sleep on to the same absolute deadline
                if rc != 0:
                    raise OSError(rc, os.strerror(rc))
                return


class VirtualClock:
    """Time that moves only when the loop sleeps: each sleep lands exactly on its deadline."""

    virtual = True

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = start_ns

    def now_ns(self) -> int:
        return self._now_ns

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns > self._now_ns:
            self._now_ns = deadline_ns

    def advance(self, ns: int) -> None:
        """Let time pass without the loop (tests use it to provoke overruns)."""
        self._now_ns += ns


class Timebase:
    """The nominal time of the current cycle, in seconds since the loop started (its grid time,
    not the wake time), for what reports on the loop from outside its cycle (status, replies)."""

    __slots__ = ("now_s",)

    def __init__(self) -> None:
        self.now_s = 0.0


# -- records -----------------------------------------------------------------------------------


class LoopStats:
    """Counters and the last `window` wake latencies and compute times (ns)."""

    def __init__(self, window: int = 1 << 16) -> None:
        self.window = window
        self.wake_latency_ns = np.zeros(window, dtype=np.int64)
        self.compute_ns = np.zeros(window, dtype=np.int64)
        self.cycles = 0
        self.overruns = 0  # cycles that ended after the next deadline
        self.missed_periods = 0  # cycles skipped, or (catch-up) started a period or more late
        self.consecutive_overruns = 0

    def record(self, wake_latency_ns: int, compute_ns: int) -> None:
        i = self.cycles % self.window
        self.wake_latency_ns[i] = wake_latency_ns
        self.compute_ns[i] = compute_ns
        self.cycles += 1

    def recent(self, count: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        n = min(self.cycles, self.window, count or self.window)
        idx = (np.arange(self.cycles - n, self.cycles)) % self.window
        return self.wake_latency_ns[idx], self.compute_ns[idx]

    def percentiles_us(self, count: int | None = None) -> dict[str, float]:
        wake, compute = self.recent(count)
        if len(wake) == 0:
            return {}
        qs = (50, 99, 99.9)
        w = np.percentile(wake, qs) / 1e3
        c = np.percentile(compute, qs) / 1e3
        return {
            "wake_p50_us": float(w[0]), "wake_p99_us": float(w[1]), "wake_p999_us": float(w[2]),
            "wake_max_us": float(wake.max() / 1e3),
            "compute_p50_us": float(c[0]), "compute_p99_us": float(c[1]), "compute_p999_us": float(c[2]),
            "compute_max_us": float(compute.max() / 1e3),
        }


@dataclass(frozen=True)
class LoopEvent:
    """Something the daemon should log; the loop never does I/O itself."""

    cycle: int
    kind: str  # "fault", "command", "state"
    text: str


#: Events the loop keeps for the main thread to log: minutes of commands at any rate the bus
#: passes, and no more memory than that if the main thread stops taking them.
EVENT_CAPACITY = 4096


class LoopEvents:
    """The loop's events, put on the control thread and taken on the main thread. Bounded: when
    the main thread falls behind (its stdout blocked, say), the events beyond `capacity` are
    counted in `dropped`, not kept; the first ones, a fault's among them, stay."""

    def __init__(self, capacity: int = EVENT_CAPACITY) -> None:
        self.capacity = capacity
        self.dropped = 0
        self._dropped_told = 0
        self._events: collections.deque[LoopEvent] = collections.deque()

    def put(self, event: LoopEvent) -> None:
        if len(self._events) < self.capacity:
            self._events.append(event)
        else:
            self.dropped += 1

    def take(self) -> tuple[list[LoopEvent], int]:
        """Every event put so far, oldest first, and how many were dropped since the last take
        (the only consumer: the deque only grows under it)."""
        taken = []
        while self._events:
            taken.append(self._events.popleft())
        dropped, self._dropped_told = self.dropped - self._dropped_told, self.dropped
        return taken, dropped


# -- the loop ----------------------------------------------------------------------------------

#: Called on the control thread after every change of state (a fault, a command): new state,
#: the fault reason ("" when none), the cycle from which it holds.
TransitionHook = Callable[[State, str, int], None]


class ControlLoop:
    def __init__(
        self,
        hal: Hal,
        pid: Pid,
        reference: Reference,
        supervisor: Supervisor,
        period_s: float,
        timebase: Timebase,
        telemetry: TelemetryRing,
        stats: LoopStats,
        inbox: Inbox,
        overrun_policy: OverrunPolicy = "skip",
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s = {period_s!r}: expected > 0")
        if overrun_policy not in ("skip", "catch-up"):
            raise ValueError(f"overrun_policy = {overrun_policy!r}: expected 'skip' or 'catch-up'")
        self.hal = hal
        self.pid = pid
        self.reference = reference
        self.supervisor = supervisor
        self.period_s = period_s
        self.period_ns = round(period_s * 1e9)
        self.timebase = timebase
        self.telemetry = telemetry
        self.stats = stats
        self.inbox = inbox
        self.overrun_policy = overrun_policy
        self.events = LoopEvents()
        self.cycle_index = 0  # the grid index of the current or next cycle
        self._run_start_cycle = 0
        self.last_u = hal.info.safe_volts
        self._safe_volts = hal.info.safe_volts
        self._hold_on_miss = supervisor.config.miss_policy == "hold"
        self._wake_latency_ns = 0
        self.last_r = math.nan
        self.last_y = math.nan
        self.gains_revision = 0  # counts the gain sets applied since start
        self.gains_since_cycle = 0  # the cycle the active gains act from
        self.hal_lost = False  # the device is gone: the loop leaves it alone for the rest of the run
        self.hal_errors = 0  # HAL calls that raised, over the run
        self._late_samples_seen = hal.late_samples  # the HAL's late_samples already told to the supervisor
        self.changes = 0  # faults and applied commands so far: which of two reports of the state is newer
        self.on_transition: TransitionHook | None = None
        self.slack: Callable[[], None] | None = None  # work for after the write (the bus link)
        self.slack_errors = 0
        self.excitation: Excitation | None = None  # the experiment playing, or to play from the next start
        self.excitation_volts = math.nan  # this cycle's excitation; NaN when none plays
        self._excitation_values: memoryview | None = None  # its volts, indexed by the cycle (Python floats)
        self._excitation_open = False  # whether it plays open loop (its value then the output)
        self._excitation_start_cycle = 0

    # -- one cycle --------------------------------------------------------------------------

    def cycle(self) -> None:
        """Read → check → compute → write, then record and apply the inbox."""
        self.timebase.now_s = t_s = self.cycle_index * self.period_s
        started = time.perf_counter_ns()
        supervisor = self.supervisor
        state_before = supervisor.state
        try:
            sample = self._sense(t_s)
            r, u, computed = self._act(sample)
        except Exception as exc:  # a bug, not the rig: it must fault the loop, never end it
            sample, r, u, computed = None, math.nan, self._safe_volts, False
            self._fault(f"internal error in the cycle: {type(exc).__name__}: {exc}")
        finished = time.perf_counter_ns()
        y, accel = (sample.hub_angle_rad, sample.tip_accel_mps2) if sample is not None else (math.nan, math.nan)
        self.last_u = u
        self.last_r, self.last_y = r, y
        self.stats.record(self._wake_latency_ns, finished - started)
        if supervisor.state is not state_before:
            self._transition()  # before the sample is in the ring: a reader of the ring knows why
        self._record(t_s, r, y, u, accel, sample is None, computed)
        self.cycle_index += 1
        self.apply_inbox()
        if self.slack is not None:
            self._run_slack()

    def _record(self, t_s: float, r: float, y: float, u: float, accel: float, missed: bool, computed: bool) -> None:
        """The cycle into the telemetry ring: the fields of ufmd.telemetry_schema, set one by one."""
        row = self.telemetry.row
        row.t_s = t_s
        row.r_rad = r
        row.y_rad = y
        row.u_volts = u
        row.accel_mps2 = accel
        row.state = self.supervisor.state
        row.missed = missed
        row.gains_revision = self.gains_revision
        row.excitation_volts = self.excitation_volts
        pid = self.pid
        if computed:
            row.p_volts = pid.p_volts
            row.i_volts = pid.i_volts
            row.d_volts = pid.d_volts
            row.saturated = pid.saturated
        else:
            row.p_volts = row.i_volts = row.d_volts = math.nan
            row.saturated = False
        self.telemetry.push()

    def _sense(self, t_s: float) -> Sample | None:
        """The sample of the cycle at `t_s`, checked (None: none came, or the device is gone)."""
        if self.hal_lost:
            return None
        try:
            sample = self.hal.read(t_s)
        except HalError as exc:
            self._count_late_samples()
            self._hal_failed(exc, "read")
            return None
        self._count_late_samples()
        if self.supervisor.state is not State.FAULT:
            reason = self.supervisor.check(sample, self.last_u)
            if reason is not None:
                self._fault(reason)
        return sample

    def _count_late_samples(self) -> None:
        """Tell the supervisor of samples the device sent after their read had timed out."""
        late = self.hal.late_samples
        if late != self._late_samples_seen:
            self.supervisor.answered_late(late - self._late_samples_seen)
            self._late_samples_seen = late

    def _act(self, sample: Sample | None) -> tuple[float, float, bool]:
        """The reference and the output of this cycle, written (the safe output unless running),
        and whether the PID computed this cycle (its terms are then the cycle's)."""
        r = math.nan
        computed = False
        self.excitation_volts = math.nan
        if self.hal_lost:
            return r, self._safe_volts, computed
        values = self._excitation_values
        if values is not None and self.supervisor.state is State.RUNNING:
            self._excite(values)
        if self.supervisor.state is State.RUNNING:
            excitation = self.excitation_volts
            if sample is None:
                self.pid.resync()
                # "hold": the last output again: the device keeps it, and its watchdog is fed
                if self._hold_on_miss and self._write(self.last_u):
                    return r, self.last_u, computed
            elif self._excitation_open and excitation == excitation:  # open loop: the excitation is the output
                if self._write(excitation):
                    return r, excitation, computed
            else:
                r = self.reference.value((self.cycle_index - self._run_start_cycle) * self.period_s)
                try:
                    u = self.pid.update(r, sample.hub_angle_rad)
                except NonFiniteInput as exc:
                    self._fault(str(exc))
                else:
                    computed = True
                    if excitation == excitation:  # closed loop: added to the PID's output, within its limits
                        law = self.pid.law
                        u = min(max(u + excitation, law.lo), law.hi)
                    if self._write(u):
                        return r, u, computed
        self.hal.safe()
        return r, self._safe_volts, computed

    def _excite(self, values: memoryview) -> None:
        """This cycle's value of the experiment; after its last, the experiment ends."""
        index = self.cycle_index - self._excitation_start_cycle
        if index < len(values):
            self.excitation_volts = values[index]
        else:
            self._end_experiment("done")

    def _write(self, volts: float) -> bool:
        try:
            self.hal.write(volts)
        except HalError as exc:
            self._hal_failed(exc, "write")
            return False
        return True

    def _hal_failed(self, exc: HalError, call: str) -> None:
        """A lost sample is a miss, counted against its budget; anything else is a fault."""
        self.hal_errors += 1
        if isinstance(exc, HalDisconnected):
            self.hal_lost = True
        if self.supervisor.state is State.FAULT:
            return
        what = f"HAL {call} failed: {type(exc).__name__}: {exc}"
        reason = self.supervisor.missed(what) if exc.transient and call == "read" else what
        if reason is not None:
            self._fault(reason)

    def _run_slack(self) -> None:
        try:
            self.slack()  # type: ignore[misc]
        except Exception as exc:  # the bus failing must never stop the control of the arm
            self.slack_errors += 1
            if self.slack_errors == 1 or self.slack_errors % 1000 == 0:
                self.events.put(LoopEvent(self.cycle_index, "slack", f"{type(exc).__name__}: {exc} (x{self.slack_errors})"))

    def _fault(self, reason: str) -> None:
        """Latch the fault and make the output safe now, in this cycle."""
        first = self.supervisor.state is not State.FAULT
        self.supervisor.latch(reason)
        self.hal.safe()  # never raises: for a device just lost, as far as it goes (its watchdog does the rest)
        if first:
            self.events.put(LoopEvent(self.cycle_index, "fault", reason))
        if self.excitation is not None:
            self._end_experiment("ended by the fault")

    def _end_experiment(self, why: str, disarm: bool = True) -> str:
        """Stop playing the experiment (open loop and running, the loop disarms unless `disarm` is
        False: the output safe); what happened, for the log."""
        excitation = self.excitation
        assert excitation is not None
        self.excitation = None
        self._excitation_values = None
        detail = f"experiment {excitation.name} {why}"
        if excitation.open_loop:
            self.pid.reset()  # out of the loop while it played: no stale integral or derivative
            if disarm and self.supervisor.state is State.RUNNING:
                self.supervisor.disarm()
                detail += ": disarmed, the output safe"
        self.events.put(LoopEvent(self.cycle_index, "experiment", detail))
        return detail

    def _transition(self) -> None:
        self.changes += 1
        if self.on_transition is not None:
            sup = self.supervisor
            self.on_transition(sup.state, sup.fault_reason, self.cycle_index)

    # -- commands (between cycles) ----------------------------------------------------------

    def arm_and_start(self) -> None:
        """Arm and start now, between cycles (what [daemon] autostart does at start-up)."""
        self.inbox.put(Arm())
        self.inbox.put(Start())
        self.apply_inbox()

    def apply_inbox(self) -> None:
        command = self.inbox.get_nowait()
        while command is not None:
            state = self.supervisor.state
            self._apply(command)
            if self.supervisor.state is not state:
                self._transition()
            command = self.inbox.get_nowait()

    def _apply(self, command: Command) -> None:
        sup = self.supervisor
        try:
            if isinstance(command, SetGains):
                self.pid.set_gains(command.gains)
                self.gains_revision += 1
                self.gains_since_cycle = self.cycle_index
                detail = f"gains {command.gains}"
            elif isinstance(command, SetReference):
                reference = command.reference
                refused = reference_violation(reference.extent(), reference.name, sup.config)
                if refused is not None:
                    raise TransitionError(refused)
                self.reference = reference
                self._run_start_cycle = self.cycle_index
                detail = f"reference {command.reference.name}"
            elif isinstance(command, Arm):
                sup.arm()
                self.pid.reset()
                detail = "armed"
            elif isinstance(command, SetExperiment):
                detail = self._set_experiment(command.experiment)
            elif isinstance(command, Start):
                sup.start()
                self._run_start_cycle = self._excitation_start_cycle = self.cycle_index
                detail = "running" + (f", experiment {self.excitation.describe()}" if self.excitation else "")
            elif isinstance(command, Disarm):
                sup.disarm()
                detail = "disarmed"
                if self.excitation is not None:
                    self._end_experiment("ended by the disarm")
            elif isinstance(command, Stop):
                sup.stop()
                detail = "stopped"
            elif isinstance(command, Reset):
                if self.hal_lost:
                    raise TransitionError(
                        "reset: the device is disconnected; once it is back, restart the daemon "
                        "(systemctl restart ufmd): it opens the device again, with the hub angle 0 where the arm stands"
                    )
                sup.reset()
                self.pid.reset()
                detail = "reset"
            else:
                raise TransitionError(f"unknown command {type(command).__name__}")
        except TransitionError as exc:
            command.reply.complete(False, str(exc), self.cycle_index)
            return
        self.changes += 1
        self.events.put(LoopEvent(self.cycle_index, "command", detail))
        command.reply.complete(True, detail, self.cycle_index, self.gains_revision)

    def _set_experiment(self, experiment: ExperimentConfig) -> str:
        """Play `experiment` from now (running) or the next start, its excitation computed whole
        now; kind "none" ends the one playing."""
        if experiment.kind == "none":
            return self._end_experiment("ended on request") if self.excitation is not None else "no experiment playing"
        refused = output_violation(experiment.extent(), experiment.describe(), (self.pid.law.lo, self.pid.law.hi))
        if refused is not None:
            raise TransitionError(refused)
        try:
            excitation = Excitation.of(experiment, self.period_s)
        except ValueError as exc:
            raise TransitionError(f"experiment {experiment.describe()}: {exc}") from None
        if self.excitation is not None:
            self._end_experiment("replaced", disarm=False)
        self.excitation = excitation
        self._excitation_values = memoryview(excitation.volts)
        self._excitation_open = excitation.open_loop
        self._excitation_start_cycle = self.cycle_index
        when = "from now" if self.supervisor.state is State.RUNNING else "from the next start"
        return f"experiment {excitation.describe()}, {when}"

    # -- the fixed-period run ---------------------------------------------------------------

    def run(
        self,
        clock: RealClock | VirtualClock,
        should_stop: Callable[[], bool],
        max_cycles: int | None = None,
        in_slack: Callable[[], None] | None = None,
    ) -> None:
        """Run cycles on the clock's grid until `should_stop()`, STOPPED or `max_cycles`;
        `in_slack` runs after each cycle, where work delays nothing but the next wake."""
        period_ns = self.period_ns
        start_ns = clock.now_ns() + period_ns
        first_cycle = self.cycle_index
        stats = self.stats
        supervisor = self.supervisor
        while not should_stop() and supervisor.state is not State.STOPPED:
            if max_cycles is not None and self.cycle_index - first_cycle >= max_cycles:
                break
            deadline = start_ns + (self.cycle_index - first_cycle) * period_ns
            clock.sleep_until(deadline)
            woke = clock.now_ns()
            late = woke - deadline
            self._wake_latency_ns = late  # from the deadline slept to, as cyclictest counts it
            if late >= period_ns:  # the next deadline has passed too: this slot is missed
                self._late_wake(late)
                if self.overrun_policy == "skip":
                    missed = late // period_ns
                    if max_cycles is not None:  # never skip past the end of the run
                        missed = min(missed, first_cycle + max_cycles - self.cycle_index)
                    stats.missed_periods += missed
                    self.cycle_index += missed
                    deadline += missed * period_ns
                    self.pid.resync()
                    if max_cycles is not None and self.cycle_index - first_cycle >= max_cycles:
                        break
                else:
                    stats.missed_periods += 1
            self.cycle()
            if clock.now_ns() > deadline + period_ns:
                stats.overruns += 1
                stats.consecutive_overruns += 1
                reason = supervisor.check_overruns(stats.consecutive_overruns)
                if reason is not None:
                    self._fault_between_cycles(reason)
            else:
                stats.consecutive_overruns = 0
            if in_slack is not None:
                in_slack()

    def _late_wake(self, late_ns: int) -> None:
        reason = self.supervisor.late(late_ns / 1e9)
        if reason is not None:
            self._fault_between_cycles(reason)

    def _fault_between_cycles(self, reason: str) -> None:
        state = self.supervisor.state
        self._fault(reason)
        if self.supervisor.state is not state:
            self.last_u = self._safe_volts
            self._transition()
