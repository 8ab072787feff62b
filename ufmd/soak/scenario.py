"""The soak's seeded scenario: what operators ask and what the rig suffers, and what each should
lead to.

One `random.Random(seed)` drives everything, so that a virtual-time run is the same run each
time. The requests are the wire's own maps (docs/messages.md), valid and invalid, each with the
verdict it must get; the faults are hal_sim.faults' kinds, switched on the simulated rig's
`FaultInjector` and off again (transient: the rig recovers, the latched fault stays until a
reset), each with whether the supervisor must detect it.
"""

from __future__ import annotations

import bisect
import math
import random
from dataclasses import dataclass
from typing import Any

from hal_sim.faults import FaultInjector, ScheduledFault
from ufmd import messages
from ufmd.pid import GainBounds
from ufmd.safety import State

#: Amplitudes within which the shipped gain bounds were shown to survive (ufmd.pid.GainBounds).
MAX_AMPLITUDE_RAD = 0.3
#: A reference that leaves the hub angle limits less their margin: the loop must refuse it.
OUT_OF_LIMITS_RAD = 1.45
#: An arm after a fault may be reset and started again once at rest within this of 0, moving
#: less than the drift in a second (one driven off while its encoder was stuck drifts back
#: slowly, and a start from far away drives the motor hard enough to saturate the accelerometer).
REST_ANGLE_RAD = 0.5
REST_DRIFT_RAD = 0.05


@dataclass(frozen=True)
class Request:
    """A request as a client sends it, and whether it must be accepted."""

    what: str  # "gains", "gains-reset" or a command name (docs/messages.md)
    message: dict[str, Any] | None
    accept: bool
    why: str  # what makes it valid or invalid, for the report


def gains_request(rng: random.Random, bounds: GainBounds, valid: bool) -> Request:
    """A set-gains request: within the bounds, or invalid in one of the ways a client errs."""
    gains = {name: round(rng.uniform(*getattr(bounds, name)), 4) for name in ("kp", "ki", "kd")}
    message: dict[str, Any] = {"v": messages.SCHEMA_VERSION, **gains, "requester": "soak"}
    if valid:
        return Request("gains", message, True, "within the bounds")
    flaw = rng.choice(("above", "below", "nan", "missing", "version", "unknown field", "text"))
    name = rng.choice(("kp", "ki", "kd"))
    lo, hi = getattr(bounds, name)
    if flaw == "above":
        message[name] = hi + rng.uniform(0.01, 10.0)
    elif flaw == "below":
        message[name] = lo - rng.uniform(0.01, 10.0)
    elif flaw == "nan":
        message[name] = math.nan
    elif flaw == "missing":
        del message[name]
    elif flaw == "version":
        message["v"] = messages.SCHEMA_VERSION + 1
    elif flaw == "unknown field":
        message["gain"] = 1.0
    else:
        message[name] = "fast"
    return Request("gains", message, False, flaw if flaw in ("version", "unknown field") else f"{name} {flaw}")


def gains_reset_request() -> Request:
    return Request("gains-reset", {"v": messages.SCHEMA_VERSION, "requester": "soak"}, True, "back to the configured")


def reference_request(rng: random.Random, valid: bool) -> Request:
    """A reference the loop must take, or one it (the loop: limits) or the bus (form) refuses."""
    amplitude = round(rng.uniform(0.05, MAX_AMPLITUDE_RAD), 3)
    if valid:
        kind = rng.choice(("square", "sine", "bang-bang", "step", "hold"))
        arguments: dict[str, Any] = {"kind": kind, "amplitude_rad": amplitude}
        if kind == "square":
            arguments |= {"period_s": round(rng.uniform(4.0, 20.0), 2), "start_s": round(rng.uniform(0, 2), 2)}
        elif kind == "sine":
            arguments["frequency_hz"] = round(rng.uniform(0.05, 0.5), 3)
        elif kind == "hold":
            arguments = {"kind": kind, "offset_rad": round(rng.uniform(-MAX_AMPLITUDE_RAD, MAX_AMPLITUDE_RAD), 3)}
        why = kind
    else:
        flaw = rng.choice(("out of limits", "unknown kind", "bad frequency"))
        arguments = {"kind": "square", "amplitude_rad": OUT_OF_LIMITS_RAD} if flaw == "out of limits" else (
            {"kind": "zigzag"} if flaw == "unknown kind" else {"kind": "sine", "frequency_hz": -1.0})
        why = flaw
    return Request("reference", {"v": messages.SCHEMA_VERSION, **arguments, "requester": "soak"}, valid, why)


def command_request(name: str, state: State) -> Request:
    """A command, accepted exactly when the state allows it (ufmd.safety's transitions)."""
    allowed = {
        "arm": (State.IDLE,), "start": (State.ARMED,), "disarm": (State.ARMED, State.RUNNING),
        "reset": (State.FAULT,), "stop": tuple(State),
    }[name]
    ok = state in allowed
    return Request(name, {"v": messages.SCHEMA_VERSION, "requester": "soak"}, ok,
                   f"in {state.name}" + ("" if ok else ": not allowed"))


# -- faults ------------------------------------------------------------------------------------

#: The kinds the soak injects, with the states in which the supervisor can see them, whether it
#: must (None: it may not, a stuck encoder faults only while driven hard), and how long the
#: driver waits for it. A short read timeout is a miss within its budget: it must NOT fault.
@dataclass(frozen=True)
class FaultKind:
    name: str  # as hal_sim.faults spells it, "read-timeout-short" aside
    states: tuple[State, ...]
    must_fault: bool | None
    wait_s: float  # how long the fault lasts at most before it is switched off undetected


ANY = (State.IDLE, State.ARMED, State.RUNNING)
FAULT_KINDS = (
    FaultKind("encoder-jump", ANY, True, 1.0),
    FaultKind("accel-nan", ANY, True, 1.0),
    FaultKind("accel-saturated", ANY, True, 1.0),
    FaultKind("dac-failure", (State.RUNNING,), True, 1.0),
    FaultKind("read-timeout", ANY, True, 1.0),
    FaultKind("read-timeout-short", ANY, False, 0.08),
    FaultKind("encoder-stuck", (State.RUNNING,), None, 20.0),
)


@dataclass
class Injection:
    kind: FaultKind
    on_cycle: int
    off_cycle: int = -1  # -1 while it lasts
    detected_cycle: int = -1  # the first fault's cycle (-1: none)


class FaultDriver:
    """Switches faults on the simulated rig on and off, and remembers each injection's span.

    A fault is switched off once the supervisor latched it, after `hold_s` (the rig recovers,
    the latch stays), or when its wait ran out undetected. `grace_s`: how long after the switch
    off a fault still belongs to it (switching an encoder jump off is a jump back)."""

    def __init__(self, faults: FaultInjector, rng: random.Random, period_s: float, hold_s: float = 0.3,
                 grace_s: float = 0.5) -> None:
        self.faults = faults
        self.rng = rng
        self.period_s = period_s
        self.hold_cycles = max(1, round(hold_s / period_s))
        self.grace_cycles = max(1, round(grace_s / period_s))
        self.injections: list[Injection] = []
        self.active: Injection | None = None
        self._jump_sign = 1.0

    def choose(self, state: State) -> FaultKind | None:
        kinds = [k for k in FAULT_KINDS if state in k.states]
        return self.rng.choice(kinds) if kinds else None

    def inject(self, kind: FaultKind, cycle: int) -> None:
        name = "read-timeout" if kind.name == "read-timeout-short" else kind.name
        if name == "encoder-jump":
            self._jump_sign = -self._jump_sign  # alternate: a jump missed and never switched off adds up less
        self.faults.switch(ScheduledFault(name, 0.0, rad=0.5 * self._jump_sign), True)  # type: ignore[arg-type]
        self.active = Injection(kind, cycle)
        self.injections.append(self.active)

    def step(self, cycle: int, state: State) -> None:
        """Once a cycle (or as often as the caller can): switch the active fault off when due."""
        active = self.active
        if active is None:
            return
        if active.detected_cycle < 0 and state is State.FAULT:
            active.detected_cycle = cycle
        waited = cycle - active.on_cycle
        held = active.detected_cycle >= 0 and cycle - active.detected_cycle >= self.hold_cycles
        if held or waited >= round(active.kind.wait_s / self.period_s):
            self.faults.clear()
            active.off_cycle = cycle
            self.active = None


@dataclass(frozen=True)
class FaultTally:
    injected: int
    detected: int  # injections the supervisor latched a fault for, in their span
    undetected: int  # injections that must fault and did not
    false: int  # faults outside every injection's span, or in the span of one that must not fault
    by_kind: dict[str, tuple[int, int]]  # kind -> (injected, detected)
    false_at_s: tuple[float, ...]  # the loop times of the first false faults


def tally_faults(injections: list[Injection], onsets: list[tuple[int, float]], grace_cycles: int,
                 end_cycle: int) -> FaultTally:
    """Each fault onset (cycle, t_s) of the rows, attributed to the last injection before it if
    its span (and the grace after) holds it."""
    starts = [inj.on_cycle for inj in injections]  # in order: one injection at a time
    detected: set[int] = set()
    false_at: list[float] = []
    for cycle, t_s in onsets:
        owner = bisect.bisect_right(starts, cycle) - 1
        if owner >= 0:
            inj = injections[owner]
            if cycle > (inj.off_cycle if inj.off_cycle >= 0 else end_cycle) + grace_cycles:
                owner = -1
        if owner < 0 or injections[owner].kind.must_fault is False:
            false_at.append(t_s)
        else:
            detected.add(owner)
    by_kind: dict[str, tuple[int, int]] = {}
    for i, inj in enumerate(injections):
        n, d = by_kind.get(inj.kind.name, (0, 0))
        by_kind[inj.kind.name] = (n + 1, d + (i in detected))
    undetected = sum(1 for i, inj in enumerate(injections) if inj.kind.must_fault and i not in detected)
    return FaultTally(len(injections), len(detected), undetected, len(false_at), by_kind, tuple(false_at[:10]))
