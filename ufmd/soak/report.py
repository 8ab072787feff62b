"""What a soak measured, and its verdict: the tallies, the memory and page-fault figures of the
control process (this one), and the printed report.

Memory is the resident set (VmRSS of /proc/self/status) sampled over the run; its slope is a
least-squares line through the samples after the warm-up (the first `WARM_UP_FRACTION` of the
run, while the ring, the caches and the allocator's arenas fill), in MiB per hour of loop time.
Major page faults are getrusage's, counted from the start of the loop: with the memory locked
(mlockall) a real-time run should take none.
"""

from __future__ import annotations

import math
import resource
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ufmd.soak.invariants import InvariantChecker
from ufmd.soak.scenario import FaultTally, Request

WARM_UP_FRACTION = 0.2
KEEP_TEXTS = 5  # the first unexpected outcomes kept in full


@dataclass
class RequestTally:
    """Requests sent, their outcomes, and those the scenario did not expect."""

    accepted: int = 0
    rejected: int = 0
    expected_accepted: int = 0
    expected_rejected: int = 0
    invalid_accepted: int = 0  # a request that had to be refused was accepted: a failure
    valid_refused: int = 0  # a valid one refused (the reason is in `first_unexpected`)
    unanswered: int = 0
    first_unexpected: list[str] = field(default_factory=list)

    def add(self, request: Request, ok: bool, detail: str) -> None:
        self.accepted += ok
        self.rejected += not ok
        self.expected_accepted += request.accept
        self.expected_rejected += not request.accept
        if ok != request.accept:
            if ok:
                self.invalid_accepted += 1
            else:
                self.valid_refused += 1
            if len(self.first_unexpected) < KEEP_TEXTS:
                verdict = "accepted" if ok else f"refused ({detail})"
                self.first_unexpected.append(f"{request.what} ({request.why}) {verdict}")

    def merge(self, data: dict[str, Any]) -> None:
        """Add a tally sent as a map (by the client process)."""
        for name, value in data.items():
            if name == "first_unexpected":
                self.first_unexpected.extend(value[:KEEP_TEXTS - len(self.first_unexpected)])
            else:
                setattr(self, name, getattr(self, name) + value)

    def as_map(self) -> dict[str, Any]:
        return asdict(self)


def resident_bytes() -> int:
    """The resident set of this process (VmRSS)."""
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise OSError("/proc/self/status has no VmRSS line")


def major_faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_majflt


class MemorySamples:
    """(loop time, resident bytes) over the run, in preallocated arrays (the samples must not
    themselves grow the process)."""

    def __init__(self, capacity: int = 1 << 16) -> None:
        self.t_s = np.full(capacity, np.nan)  # written whole now: its pages are resident from the start
        self.resident = np.full(capacity, np.nan)
        self.count = 0
        self.major_faults_at_start = major_faults()

    def sample(self, t_s: float) -> None:
        if self.count < len(self.t_s):
            self.t_s[self.count] = t_s
            self.resident[self.count] = resident_bytes()
            self.count += 1

    def slope_mib_per_h(self) -> float:
        """The resident set's slope after the warm-up; nan with fewer than 3 samples after it."""
        t = self.t_s[:self.count]
        if self.count < 3:
            return math.nan
        kept = t >= t[0] + WARM_UP_FRACTION * (t[-1] - t[0])
        if np.count_nonzero(kept) < 3:
            return math.nan
        slope_bytes_per_s = np.polyfit(t[kept], self.resident[:self.count][kept], 1)[0]
        return float(slope_bytes_per_s * 3600 / (1 << 20))

    def major_faults_since_start(self) -> int:
        return major_faults() - self.major_faults_at_start


@dataclass(frozen=True)
class LoopFigures:
    cycles: int
    loop_s: float  # loop time run (virtual or real)
    wall_s: float
    overruns: int
    missed_periods: int
    misses: int
    late_wakes: int


@dataclass(frozen=True)
class Report:
    mode: str  # "virtual time" or "real time"
    seed: int
    loop: LoopFigures
    checker: InvariantChecker
    faults: FaultTally
    requests: RequestTally
    slope_mib_per_h: float
    resident_mib: float  # at the end
    major_faults: int  # after the start of the loop
    telemetry: tuple[int, int] | None = None  # (received, lost) at a subscriber; None: no subscriber
    notes: tuple[str, ...] = ()  # what else the run says (the real-time set-up, the clients)

    @property
    def failed(self) -> bool:
        """Any invariant violated, a false fault, a must-fault injection undetected, a request
        that had to be refused accepted, or one never answered."""
        return bool(self.checker.violations or self.faults.false or self.faults.undetected
                    or self.requests.invalid_accepted or self.requests.unanswered)

    def _slope(self) -> str:
        if math.isnan(self.slope_mib_per_h):
            return "slope not measured (too few samples after the warm-up: run longer)"
        return f"slope {self.slope_mib_per_h:+.3f} MiB/h after the first {WARM_UP_FRACTION:.0%} of the run"

    def text(self) -> str:
        lp, f, r, c = self.loop, self.faults, self.requests, self.checker
        rate = lp.cycles / lp.wall_s if lp.wall_s > 0 else math.nan
        lines = [
            f"soak ({self.mode}, seed {self.seed}): {lp.cycles:,} cycles, {lp.loop_s / 3600:.3f} h of loop time in "
            f"{lp.wall_s:.1f} s of wall time ({rate:,.0f} cycles/s)",
            f"invariants: {c.rows:,} rows checked, {c.violations:,} violations"
            + "".join(f"; {k}: {n}" for k, n in c.counts.items() if n),
            *(f"  {v.line()}" for v in c.first),
            f"faults: {f.injected:,} injected, {f.detected:,} detected, {f.undetected:,} undetected that must fault, "
            f"{f.false:,} false",
            *([("  " + ", ".join(f"{k} {n}/{d}" for k, (n, d) in sorted(f.by_kind.items())) + " (injected/detected)")]
              if f.by_kind else []),
            *(f"  false fault at t = {t:.3f} s" for t in f.false_at_s),
            f"requests: {r.accepted:,} accepted, {r.rejected:,} rejected (expected {r.expected_accepted:,} and "
            f"{r.expected_rejected:,}); {r.invalid_accepted:,} invalid accepted, {r.valid_refused:,} valid refused, "
            f"{r.unanswered:,} unanswered",
            *(f"  {text}" for text in r.first_unexpected),
        ]
        if self.telemetry is not None:
            received, lost = self.telemetry
            share = lost / (received + lost) if received + lost else 0.0
            lines.append(f"telemetry at the subscriber: {received:,} samples received, {lost:,} lost ({share:.3%})")
        lines += [
            f"loop: {lp.overruns:,} overruns, {lp.missed_periods:,} missed periods, {lp.late_wakes:,} late wakes, "
            f"{lp.misses:,} cycles without a sample",
            f"memory: resident {self.resident_mib:.1f} MiB at the end, {self._slope()}; "
            f"{self.major_faults} major page faults after the start",
            *self.notes,
            f"soak: {'FAILED' if self.failed else 'passed'}",
        ]
        return "\n".join(lines)
