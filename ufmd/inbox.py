"""Requests to the control loop from other threads, applied between cycles.

Anything that changes the loop (gains, state, reference, experiment) is a frozen `Command` put
on the `Inbox`; the loop drains it without blocking after each cycle's write, so every change
lands at a cycle boundary, all at once (LinuxCNC's rule: parameters change only between cycles). The
sender may wait on the command's `Reply` for the outcome and the cycle that applied it.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field

from ufmd.pid import PidGains
from ufmd.reference import ExperimentConfig, Reference


class Reply:
    """Filled in by the loop once the command is applied (or refused)."""

    __slots__ = ("_done", "ok", "detail", "cycle", "gains_revision")

    def __init__(self) -> None:
        self._done = threading.Event()
        self.ok = False
        self.detail = ""
        self.cycle = -1
        self.gains_revision = -1

    def complete(self, ok: bool, detail: str, cycle: int, gains_revision: int = -1) -> None:
        """`cycle`: the first cycle the outcome holds for; `gains_revision`: the gain set then active."""
        self.ok, self.detail, self.cycle, self.gains_revision = ok, detail, cycle, gains_revision
        self._done.set()

    def wait(self, timeout_s: float) -> bool:
        return self._done.wait(timeout_s)


@dataclass(frozen=True)
class Command:
    reply: Reply = field(default_factory=Reply, compare=False, kw_only=True)


@dataclass(frozen=True)
class SetGains(Command):
    gains: PidGains


@dataclass(frozen=True)
class SetReference(Command):
    reference: Reference


@dataclass(frozen=True)
class SetExperiment(Command):
    """Play `experiment` (from now if running, else from the next start); kind "none" ends the
    one playing."""

    experiment: ExperimentConfig


@dataclass(frozen=True)
class Arm(Command):
    pass


@dataclass(frozen=True)
class Start(Command):
    pass


@dataclass(frozen=True)
class Disarm(Command):
    pass


@dataclass(frozen=True)
class Stop(Command):
    pass


@dataclass(frozen=True)
class Reset(Command):
    pass


class Inbox:
    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[Command] = queue.SimpleQueue()

    def put(self, command: Command) -> Reply:
        self._queue.put(command)
        return command.reply

    def get_nowait(self) -> Command | None:
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return None
