"""Real-time set-up of the control thread, and a report of what it obtained.

The set-up runs inside the control thread, after every other part of the daemon is up and just
before the first cycle (docs/architecture.md, "Processes and threads"): threads inherit their
scheduling from their creator, so the policy and the affinity are set on the calling thread
alone (its native thread id), never on the process. Memory locking is process-wide by nature.

Steps, in the order they run (the slow memory steps first, SCHED_FIFO last, so that start-up
work never runs at real-time priority):

1. `mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`: every page, once touched, stays in RAM
   (never swapped out, so never a major fault in the hot path). MCL_ONFAULT locks pages as they
   are first touched instead of making every mapping resident at once: what nobody touches
   (OpenBLAS's 32 MiB buffers, the unused part of each thread's 8 MiB stack, a library's unused
   pages) costs no RAM. The pages the loop uses are touched by its first cycles and by the heap
   pre-fault below, so the steady loop takes no page faults either.
2. heap pre-fault: malloc trimming and mmap allocations off, then one block touched and freed,
   so that later allocations reuse resident pages instead of asking the kernel.
3. garbage collector: a full collection, `gc.freeze()` of everything start-up left, automatic
   collection off; `SlackCollector` runs the collector's own generational schedule only where
   the loop calls it, after the write (everything after the write can wait for slack).
4. `/dev/cpu_dma_latency` held open with 0 written: the CPUs stay out of deep idle states.
5. CPU affinity of the control thread.
6. SCHED_FIFO with the configured priority.
7. The process's other threads (the main thread's supervision, the I/O thread; the heartbeat,
   started later, takes its creator's) under SCHED_FIFO at a priority below the loop's
   (`companion_priority`, 1, at most `fifo_priority` - 1): each of them takes
   the GIL now and then, and one that a busy neighbour at normal priority preempts while it holds
   the GIL stalls the loop behind it for as long as the neighbour runs (a priority inversion:
   five 1 kHz cycles in a row overran so, with a few CPU-bound processes beside the daemon).
   With SCHED_RESET_ON_FORK, so that the processes and threads they start later (the bus
   process) run at normal priority.

Each step that the system refuses is reported as refused with the reason and what would grant
it; the loop runs anyway. `RealTime` undoes the process-wide steps on exit.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import gc
import os
import struct
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

from ufmd.loop import ControlLoop, RealClock, VirtualClock

CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")
GIL_SWITCH_INTERVAL_S = 0.0005  # another runnable thread yields the GIL to the loop this soon

Outcome = Literal["obtained", "refused", "off"]


@dataclass(frozen=True)
class RtConfig:
    fifo_priority: int = 80  # SCHED_FIFO priority of the control thread, 1..99; 0 keeps SCHED_OTHER
    cpus: tuple[int, ...] = ()  # CPUs the control thread may run on; () leaves the affinity alone
    lock_memory: bool = True  # mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT): touched pages stay in RAM
    prefault_heap_bytes: int = 8 << 20  # heap touched once and kept resident; 0 skips
    gc_policy: Literal["slack", "default"] = "slack"  # "slack": frozen, collected after the write
    cpu_dma_latency: bool = True  # hold /dev/cpu_dma_latency at 0 us
    companion_priority: int = 1  # SCHED_FIFO of the other threads, at most fifo_priority - 1; 0 (or no FIFO) leaves them

    def __post_init__(self) -> None:
        if not 0 <= self.fifo_priority <= 99:
            raise ValueError(f"fifo_priority = {self.fifo_priority}: expected 0 (off) .. 99")
        if any(cpu < 0 for cpu in self.cpus) or len(set(self.cpus)) != len(self.cpus):
            raise ValueError(f"cpus = {list(self.cpus)}: expected distinct CPU numbers >= 0")
        if not 0 <= self.companion_priority <= 98:
            raise ValueError(f"companion_priority = {self.companion_priority}: expected 0 (off) .. 98")
        if self.prefault_heap_bytes < 0:
            raise ValueError(f"prefault_heap_bytes = {self.prefault_heap_bytes}: expected >= 0")
        if self.gc_policy not in ("slack", "default"):
            raise ValueError(f"gc_policy = {self.gc_policy!r}: expected 'slack' or 'default'")


@dataclass(frozen=True)
class Step:
    key: str  # "mlock", "prefault", "gc", "dma_latency", "affinity", "fifo", "companions"
    label: str  # what was asked for, as an operator reads it
    outcome: Outcome
    detail: str = ""  # what was obtained, or why not and what would grant it

    def text(self) -> str:
        return f"{self.label} ({self.detail})" if self.detail else self.label


@dataclass(frozen=True)
class RtReport:
    steps: tuple[Step, ...]

    def outcome(self, key: str) -> Outcome:
        return next((s.outcome for s in self.steps if s.key == key), "off")

    @property
    def fifo(self) -> bool:
        """Whether the control thread runs under SCHED_FIFO."""
        return self.outcome("fifo") == "obtained"

    def summary(self) -> str:
        """The one log line: what was obtained, what was not and why, what was switched off."""
        parts = []
        for outcome, title in (("obtained", "obtained"), ("refused", "NOT obtained"), ("off", "off")):
            steps = [s.text() for s in self.steps if s.outcome == outcome]
            if steps:
                parts.append(f"{title}: {', '.join(steps)}")
        return "real time: " + "; ".join(parts)

    def short(self) -> str:
        """A few words for a status line: how many of the requested steps were obtained."""
        asked = [s for s in self.steps if s.outcome != "off"]
        refused = [s.label for s in asked if s.outcome == "refused"]
        text = f"real time {len(asked) - len(refused)}/{len(asked)}"
        return f"{text} (not: {', '.join(refused)})" if refused else text


class Libc:
    """The C library calls the set-up needs, raising OSError as the os module does."""

    MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
    M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4

    def __init__(self) -> None:
        self._c = ctypes.CDLL(None, use_errno=True)  # the process's own symbols, libc's among them

    def mlockall(self) -> None:
        if self._c.mlockall(self.MCL_CURRENT | self.MCL_FUTURE | self.MCL_ONFAULT) != 0:
            raise _errno_error()

    def munlockall(self) -> None:
        if self._c.munlockall() != 0:
            raise _errno_error()

    def mallopt(self, param: int, value: int) -> None:
        if self._c.mallopt(param, value) != 1:
            raise OSError(f"mallopt({param}, {value}) refused")

    def mlock(self, address: int, length: int) -> None:
        self._c.mlock.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        if self._c.mlock(address, length) != 0:
            raise _errno_error()


def _errno_error() -> OSError:
    code = ctypes.get_errno()
    return OSError(code, os.strerror(code))


def _why(exc: OSError, hints: dict[int, str]) -> str:
    """The refusal as a reason and, where known, what grants the step."""
    reason = exc.strerror or str(exc)
    hint = hints.get(exc.errno or 0)
    return f"{reason}; {hint}" if hint else reason


# -- the steps ---------------------------------------------------------------------------------


def lock_memory(libc: Libc) -> Step:
    try:
        libc.mlockall()
    except OSError as exc:
        hints = {errno.EPERM: "needs CAP_IPC_LOCK", errno.ENOMEM: "exceeds RLIMIT_MEMLOCK (LimitMEMLOCK=infinity)"}
        return Step("mlock", "mlockall", "refused", _why(exc, hints))
    return Step("mlock", "mlockall", "obtained")


def prefault_heap(nbytes: int, libc: Libc) -> Step:
    label = f"heap pre-fault {nbytes / 2**20:g} MiB"
    try:
        libc.mallopt(Libc.M_TRIM_THRESHOLD, -1)
        libc.mallopt(Libc.M_MMAP_MAX, 0)
    except OSError as exc:
        return Step("prefault", label, "refused", f"malloc tuning refused: {exc}; pages would go back to the kernel")
    bytearray(nbytes)  # zero-filled, so every page is touched; freed, it stays in the untrimmed heap
    return Step("prefault", label, "obtained")


def lock_main_heap(config: RtConfig, libc: Libc | None = None, maps: Path = Path("/proc/self/maps")) -> str:
    """The heap's every page made resident and locked now, before the loop starts; what was done.

    mlockall's MCL_ONFAULT locks a page only once it is touched (so that reserved but unused
    memory, thread stacks and arenas, costs nothing), and start-up leaves heap pages never
    touched: in free chunks, and in blocks allocated and never written. Touched later one by
    one, they made the resident memory creep up for tens of minutes (about 4 MiB/h in a
    real-time soak) although nothing leaked. The heap is the main thread's arena; the control
    thread's own is pre-faulted by its set-up (`prefault_heap`)."""
    if not config.lock_memory:
        return "off"
    heap = next((line.split()[0] for line in maps.read_text().splitlines() if line.endswith("[heap]")), None)
    if heap is None:
        return "no [heap] mapping"
    start, end = (int(x, 16) for x in heap.split("-"))
    try:
        (libc or Libc()).mlock(start, end - start)
    except OSError as exc:
        return f"NOT locked: {_why(exc, {errno.EPERM: 'needs CAP_IPC_LOCK', errno.ENOMEM: 'exceeds RLIMIT_MEMLOCK'})}"
    return f"{(end - start) / 2**20:.1f} MiB locked resident"


def freeze_garbage() -> Step:
    """Collect once, freeze what start-up left and stop automatic collection (see SlackCollector)."""
    gc.collect()
    gc.freeze()
    gc.disable()
    return Step("gc", "gc in slack", "obtained", f"{gc.get_freeze_count()} objects frozen")


def hold_dma_latency(path: Path) -> tuple[Step, int | None]:
    """Open the PM QoS device and write 0 us; the request lasts while the descriptor is open."""
    label = "cpu_dma_latency 0 us"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        hints = {errno.EACCES: f"needs write access to {path} (systemd/60-ufmd.rules)", errno.ENOENT: "no PM QoS device"}
        return Step("dma_latency", label, "refused", _why(exc, hints)), None
    try:
        os.write(fd, struct.pack("i", 0))
    except OSError as exc:
        os.close(fd)
        return Step("dma_latency", label, "refused", _why(exc, {})), None
    return Step("dma_latency", label, "obtained"), fd


def set_affinity(cpus: tuple[int, ...], tid: int) -> Step:
    label = f"CPUs {list(cpus)}"
    try:
        os.sched_setaffinity(tid, cpus)
    except OSError as exc:
        hints = {errno.EINVAL: f"this machine has CPUs {sorted(os.sched_getaffinity(0))}"}
        return Step("affinity", label, "refused", _why(exc, hints))
    return Step("affinity", label, "obtained")


def set_fifo(priority: int, tid: int) -> Step:
    label = f"SCHED_FIFO {priority}"
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        hints = {errno.EPERM: f"needs CAP_SYS_NICE or LimitRTPRIO>={priority}"}
        return Step("fifo", label, "refused", _why(exc, hints))
    return Step("fifo", label, "obtained")


def raise_companions(priority: int, control_tid: int) -> tuple[Step, tuple[int, ...]]:
    """SCHED_FIFO `priority` for the process's other Python threads; the ids it raised."""
    label = f"other threads SCHED_FIFO {priority}"
    tids = tuple(t.native_id for t in threading.enumerate() if t.native_id not in (None, control_tid))
    raised: list[int] = []
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
            raised.append(tid)
    except OSError as exc:
        lower_companions(tuple(raised))
        hints = {errno.EPERM: f"needs CAP_SYS_NICE or LimitRTPRIO>={priority}"}
        return Step("companions", label, "refused", _why(exc, hints)), ()
    return Step("companions", label, "obtained", f"{len(tids)} threads"), tids


def lower_companions(tids: tuple[int, ...]) -> None:
    """Back to SCHED_OTHER (threads that have ended since are passed over)."""
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


class SlackCollector:
    """The collector's generational schedule (gc.get_threshold), run only when the loop calls
    it after a cycle: gc.get_count() counts since the last collection of each generation."""

    __slots__ = ("_t0", "_t1", "_t2")

    def __init__(self) -> None:
        self._t0, self._t1, self._t2 = gc.get_threshold()

    def __call__(self) -> None:
        c0, c1, c2 = gc.get_count()
        if c0 >= self._t0:
            gc.collect(2 if c2 >= self._t2 else 1 if c1 >= self._t1 else 0)


# -- the set-up as a whole ---------------------------------------------------------------------


class RealTime:
    """Applies the set-up to the calling thread (and the priority of the others) on enter; on
    exit lowers the others again, closes the latency request, gives the collector back and
    unlocks memory."""

    def __init__(self, config: RtConfig, libc: Libc | None = None, dma_latency_path: Path = CPU_DMA_LATENCY) -> None:
        self.config = config
        self._libc = libc
        self._dma_latency_path = dma_latency_path
        self._dma_fd: int | None = None
        self._companions: tuple[int, ...] = ()
        self.report = RtReport(())
        self.in_slack: Callable[[], None] | None = None

    def __enter__(self) -> RealTime:
        cfg = self.config
        libc = self._libc or Libc()
        tid = threading.get_native_id()
        steps = [
            lock_memory(libc) if cfg.lock_memory else Step("mlock", "mlockall", "off"),
            prefault_heap(cfg.prefault_heap_bytes, libc) if cfg.prefault_heap_bytes else Step("prefault", "heap pre-fault", "off"),
        ]
        if cfg.gc_policy == "slack":
            steps.append(freeze_garbage())
            self.in_slack = SlackCollector()
        else:
            steps.append(Step("gc", "gc in slack", "off", "automatic collection"))
        if cfg.cpu_dma_latency:
            step, self._dma_fd = hold_dma_latency(self._dma_latency_path)
            steps.append(step)
        else:
            steps.append(Step("dma_latency", "cpu_dma_latency", "off"))
        steps.append(set_affinity(cfg.cpus, tid) if cfg.cpus else Step("affinity", "CPU affinity", "off"))
        fifo = set_fifo(cfg.fifo_priority, tid) if cfg.fifo_priority else Step("fifo", "SCHED_FIFO", "off")
        steps.append(fifo)
        companion = min(cfg.companion_priority, cfg.fifo_priority - 1)  # always below the loop
        if companion >= 1 and fifo.outcome == "obtained":  # never above a loop that is not FIFO
            step, self._companions = raise_companions(companion, tid)
            steps.append(step)
        else:
            steps.append(Step("companions", "other threads SCHED_FIFO", "off"))
        self.report = RtReport(tuple(steps))
        self._libc = libc
        return self

    def __exit__(self, *_: object) -> None:
        lower_companions(self._companions)
        self._companions = ()
        if self._dma_fd is not None:
            os.close(self._dma_fd)
            self._dma_fd = None
        if self.report.outcome("gc") == "obtained":
            gc.unfreeze()
            gc.enable()
        if self.report.outcome("mlock") == "obtained" and self._libc is not None:
            self._libc.munlockall()


class ControlThread:
    """The loop in its own thread, set up for real time from inside that thread just before
    its first cycle; `start` returns once the set-up is done, with its report."""

    def __init__(
        self,
        loop: ControlLoop,
        clock: RealClock | VirtualClock,
        config: RtConfig,
        should_stop: Callable[[], bool],
        max_cycles: int | None = None,
    ) -> None:
        self.loop = loop
        self.clock = clock
        self.config = config
        self.should_stop = should_stop
        self.max_cycles = max_cycles
        self.report = RtReport(())
        self.started = threading.Event()  # the set-up is applied (or failed): the loop runs now
        self.done = threading.Event()
        self.error: BaseException | None = None  # what ended the loop, if not its own stop
        self._thread = threading.Thread(target=self._run, name="ufmd-control", daemon=True)

    def start(self) -> RtReport:
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self._thread.start()
        self.started.wait()
        return self.report

    def join(self, timeout_s: float | None = None) -> None:
        self._thread.join(timeout_s)

    def _run(self) -> None:
        try:
            with RealTime(self.config) as rt:
                self.report = rt.report
                self.started.set()
                self.loop.run(self.clock, self.should_stop, self.max_cycles, in_slack=rt.in_slack)
        except BaseException as exc:  # kept for the daemon, which must not call this end clean
            self.error = exc
        finally:
            self.loop.hal.safe()
            self.started.set()
            self.done.set()
