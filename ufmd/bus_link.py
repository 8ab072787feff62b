"""The control process's end of the Zenoh interface: the bus runs in a process of its own, and
this module is all the control process knows of it.

Why a process (docs/architecture.md, "Processes and threads"): Zenoh's threads, the decoding
of requests, the encoding of telemetry and the prediction of what requested gains will do all
run Python or take the GIL; in another process none of them can hold the control thread off.
The control process holds no Zenoh at all. What crosses over:

- telemetry: the loop's ring, in shared memory (ufmd.telemetry), read by the bus process;
- requests (already validated there) and their replies: the link (ufmd.link), drained without
  blocking by the control thread in its slack, after the write, so every change lands at a cycle
  boundary and its reply names that cycle;
- state changes (a fault, a command) the moment they happen, and a status snapshot every
  status interval.

The bus process is spawned (not forked: a Zenoh session does not survive a fork, and the child
should hold nothing of ours), gets the daemon's configuration in its first message, and exits
when the link closes. If it dies, the daemon starts a new one; the loop never waits for it.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

from ufmd.inbox import Arm, Command, Disarm, Reset, SetExperiment, SetGains, SetReference, Start, Stop
from ufmd.link import Link, LinkClosed
from ufmd.loop import ControlLoop
from ufmd.pid import PidGains
from ufmd.recordings import RecordRequest
from ufmd.reference import ExperimentConfig, ReferenceConfig
from ufmd.safety import State
from ufmd.store import Saving
from ufmd.telemetry import SharedRing
from ufmd.typed import ConfigError, build

log = logging.getLogger("ufmd.bus")

_COMMANDS: dict[str, type[Command]] = {"arm": Arm, "start": Start, "disarm": Disarm, "stop": Stop, "reset": Reset}
FLUSH_RETRY_S = 0.001  # at the end, how often replies the link could not take are tried again
START_TIMEOUT_S = 20.0  # the bus process's start-up: Python, Zenoh, the session and its keys


SaveGains = Callable[[PidGains | None, str], Saving | None]
SubmitRecording = Callable[[RecordRequest], None]


@dataclass
class _Request:
    """A request from the bus on its way through the loop."""

    message: dict[str, Any]
    command: Command
    saving: Saving | None = None  # a gain set's write to the state directory, until the loop has it
    answer: bool = True  # False once its bus process is gone: a new one must not get its reply


class BusLink:
    """Requests in, replies and state out; `poll` is the loop's slack task.

    A gain set is saved before it is applied, and applied before it is answered: `save_gains`
    (the state directory's I/O thread) writes it while the loop runs on, and the loop takes it
    at the first cycle boundary after the write is done; one that cannot be written is refused
    with the reason, the active gains untouched. Gain sets apply in the order they came;
    commands never wait for the disk. A recording request is not the loop's: it goes, with the
    cycle it was taken at, to the main thread that owns the recordings (`record`), which answers
    it in its own time."""

    def __init__(self, loop: ControlLoop, requests_per_cycle: int, save_gains: SaveGains | None = None,
                 record: SubmitRecording | None = None) -> None:
        self.loop = loop
        self.requests_per_cycle = requests_per_cycle
        self._save_gains = save_gains
        self._record = record
        self.link: Link | None = None
        self._pending: list[_Request] = []  # in the order they came
        self._outbox: collections.deque[dict[str, Any]] = collections.deque()  # replies the link could not take yet
        self.bad_requests = 0
        self.lost_links = 0
        loop.on_transition = self._on_transition

    def attach(self, link: Link | None) -> None:
        """A new link (a new bus process): what the old one asked is answered by nobody, but a
        gain set being saved is still applied (the state directory and the loop agree)."""
        self.link = link
        self._outbox.clear()
        for request in self._pending:
            request.answer = False

    # -- the control thread ---------------------------------------------------------------

    def poll(self) -> None:
        link = self.link
        if link is not None:
            try:
                if self._flush(link):  # replies first: while the bus cannot take them, no new requests
                    for _ in range(self.requests_per_cycle):
                        message = link.receive_nowait()
                        if message is None:
                            break
                        self._request(message)
            except LinkClosed:
                self._lost(link)
        if self._pending:
            self._take_saved()
            self.loop.apply_inbox()  # a cycle boundary: apply now, answer now
            self._answer()

    def _request(self, message: dict[str, Any]) -> None:
        if message.get("kind") != "request":
            return
        try:
            command = self._command(message, self.loop.telemetry.seq, self.loop.cycle_index)
        except (ConfigError, ValueError, KeyError, TypeError) as exc:  # the bus validated it: a bug, or a foreign peer
            self.bad_requests += 1
            self._send_reply(self._reply(message.get("id"), False, f"bad request: {exc}", self.loop.cycle_index))
            return
        if isinstance(command, SetGains) and self._save_gains is not None:
            requester, reset = str(message.get("requester", "")), bool(message.get("reset"))
            saving = self._save_gains(None if reset else command.gains, requester)
            if saving is None:
                self._send_reply(self._reply(message.get("id"), False, "not applied: the state directory's writer is "
                                             "behind with earlier requests; try again", self.loop.cycle_index))
                return
            self._pending.append(_Request(message, command, saving))
            return
        if isinstance(command, RecordRequest):
            if self._record is None:
                self._send_reply(self._reply(message.get("id"), False, "no recordings: the daemon has no state "
                                             "directory to keep them in ([daemon] state_dir, --state-dir)",
                                             self.loop.cycle_index))
                return
            self._record(command)
        else:
            self.loop.inbox.put(command)
        self._pending.append(_Request(message, command))

    def _take_saved(self) -> None:
        """Gain sets now on disk go to the loop's inbox, in order; one that could not be saved
        is refused with the reason."""
        kept = []
        writing = False  # an earlier gain set still being written: the later ones wait for it
        for request in self._pending:
            saving = request.saving
            if saving is not None:
                if writing or not saving.done():
                    writing = True
                    kept.append(request)
                    continue
                request.saving = None
                if saving.error:
                    self._answer_one(request, False, f"not saved, so not applied: {saving.error}", self.loop.cycle_index)
                    continue
                self.loop.inbox.put(request.command)
            kept.append(request)
        self._pending = kept

    def _answer(self) -> None:
        still = []
        for request in self._pending:
            reply = request.command.reply
            if request.saving is not None or not reply.wait(0):
                still.append(request)
                continue
            self._answer_one(request, reply.ok, reply.detail, reply.cycle, reply.gains_revision)
        self._pending = still

    def _answer_one(self, request: _Request, ok: bool, detail: str, cycle: int, gains_revision: int = -1) -> None:
        if request.answer:
            reply = self._reply(request.message.get("id"), ok, detail, cycle, gains_revision)
            run = getattr(request.command.reply, "run", None)
            if run:
                reply["run"] = run
            self._send_reply(reply)

    def _send_reply(self, reply: dict[str, Any]) -> None:
        """A reply is never dropped: one the link cannot take now waits in the outbox, in order."""
        self._outbox.append(reply)
        link = self.link
        if link is not None:
            try:
                self._flush(link)
            except LinkClosed:
                self._lost(link)

    def _flush(self, link: Link) -> bool:
        """Send what the outbox holds, as far as the link takes it; True once it is empty."""
        outbox = self._outbox
        while outbox:
            if not link.send(outbox[0]):
                return False
            outbox.popleft()
        return True

    @staticmethod
    def _command(message: dict[str, Any], seq: int = 0, cycle: int = 0) -> Command:
        """The request as the loop's command; `seq` and `cycle`, the ring's and the loop's count
        where it was taken (where a recording starts or stops)."""
        name = message["command"]
        if name == "gains":
            return SetGains(build(PidGains, message["gains"], "gains"))
        if name == "reference":
            return SetReference(build(ReferenceConfig, message["reference"], "reference").build())
        if name == "experiment":
            return SetExperiment(build(ExperimentConfig, message["experiment"], "experiment"))
        if name == "record":
            record = message["record"]
            return RecordRequest(str(record["action"]), str(record.get("label", "")), str(record.get("requester", "")),
                                 seq, cycle)
        return _COMMANDS[name]()

    def _reply(self, request_id: Any, ok: bool, detail: str, cycle: int, gains_revision: int = -1) -> dict[str, Any]:
        """A reply, with what the request may have changed as it stands now."""
        loop = self.loop
        return {"kind": "reply", "id": request_id, "ok": ok, "detail": detail, "cycle": cycle,
                "gains_revision": gains_revision, "state": loop.supervisor.state.name,
                "reference": loop.reference.name, "changes": loop.changes}

    def _on_transition(self, state: State, reason: str, cycle: int) -> None:
        self._send({"kind": "state", "state": state.name, "fault": reason, "cycle": cycle,
                    "fault_count": self.loop.supervisor.fault_count, "output_volts": self.loop.last_u,
                    "changes": self.loop.changes})

    def _send(self, message: dict[str, Any]) -> None:
        link = self.link
        if link is None:
            return
        try:
            link.send(message)
        except LinkClosed:
            self._lost(link)

    def _lost(self, link: Link) -> None:
        if self.link is link:
            self.link = None
            self.lost_links += 1

    # -- the daemon's main thread ---------------------------------------------------------

    def send_status(self, snapshot: dict[str, Any]) -> None:
        self._send({"kind": "status", **snapshot})

    def close(self, saves_timeout_s: float = 2.0) -> None:
        """Answer what waits and say goodbye. The loop has stopped (nothing runs any more), but a
        gain set already being saved is waited for and applied, so that its reply is true: the
        next start uses it. The rest are refused: the daemon is stopping."""
        deadline = time.monotonic() + saves_timeout_s
        for request in self._pending:
            if request.saving is not None:
                request.saving.wait(max(0.0, deadline - time.monotonic()))
        self._take_saved()
        self.loop.apply_inbox()
        self._answer()
        for request in self._pending:
            if request.saving is None:
                self._answer_one(request, False, "the daemon is stopping", self.loop.cycle_index)
            elif request.answer:  # the write may yet land: say so, never "not applied"
                self._send_reply({**self._reply(request.message.get("id"), False, "the daemon is stopping while "
                                                "these gains are being saved: the next start may use them",
                                                self.loop.cycle_index), "in_doubt": True})
        self._pending = []
        link = self.link
        try:
            while link is not None and not self._flush(link) and time.monotonic() < deadline:
                time.sleep(FLUSH_RETRY_S)  # the bus process reads on until it has the goodbye
        except LinkClosed:
            self._lost(link)  # type: ignore[arg-type]
        self._send({"kind": "bye"})


def loop_status(loop: ControlLoop) -> dict[str, Any]:
    """What the loop can say of itself, for the status message (the bus adds its own part)."""
    sup = loop.supervisor
    stats = loop.stats
    window = max(1, round(1.0 / loop.period_s))
    percentiles = {k: (v if v == v else None) for k, v in stats.percentiles_us(window).items()}
    return {
        "state": sup.state.name,
        "fault": sup.fault_reason,
        "fault_count": sup.fault_count,
        "cycle": loop.cycle_index,
        "t_s": loop.timebase.now_s,
        "period_s": loop.period_s,
        "reference": loop.reference.name,
        "experiment": loop.excitation.describe() if loop.excitation is not None else "",
        "gains": dataclasses.asdict(loop.pid.gains),
        "gains_revision": loop.gains_revision,
        "gains_since_cycle": loop.gains_since_cycle,
        "output_volts": loop.last_u,
        "hal_lost": loop.hal_lost,
        "changes": loop.changes,
        "loop": {
            "cycles": stats.cycles, "overruns": stats.overruns, "missed_periods": stats.missed_periods,
            "late_wakes": sup.late_wakes, "misses": sup.misses, "late_samples": sup.late_samples, "hal_errors": loop.hal_errors, **percentiles,
        },
    }


#: BLAS on one thread in the bus process. Its linear algebra is a few tiny matrices per gain
#: set's prediction (ufmd.predict: the model's poles, the link's expm), and OpenBLAS's pool spins
#: its threads after each call: at 10 gain sets a second that doubled the bus's CPU, a core of
#: the rig PC's two. Read by OpenBLAS as numpy and scipy load, hence set at the spawn.
BUS_ENVIRONMENT = {"OPENBLAS_NUM_THREADS": "1"}


class BusProcess:
    """The bus process: started with the daemon's setup, watched, restarted, stopped."""

    def __init__(self, setup: dict[str, Any], ring: SharedRing, lock_fd: int = -1) -> None:
        """`lock_fd`: the state directory's lock, which the bus process holds too, so that no
        new daemon takes the directory while an old bus process still writes its audit log."""
        self.setup = setup
        self.ring = ring
        self.lock_fd = lock_fd
        self.proc: subprocess.Popen[bytes] | None = None
        self.link: Link | None = None
        self.where = ""
        self.starts = 0

    def start(self, timeout_s: float = START_TIMEOUT_S) -> Link:
        """Spawn it and wait until its Zenoh session is open and its keys declared."""
        link, theirs = Link.pair()
        command = [sys.executable, "-m", "ufmd.bus_process", "--link-fd", str(theirs.fileno()),
                   "--ring-fd", str(self.ring.fd), "--ring-capacity", str(self.ring.ring.capacity)]
        # A process group of its own: Ctrl-C at the terminal signals the daemon's group, and the
        # daemon, not this child (which may still be importing Zenoh), decides when the bus goes.
        kept = (theirs.fileno(), self.ring.fd) + ((self.lock_fd,) if self.lock_fd >= 0 else ())
        self.proc = subprocess.Popen(command, pass_fds=kept, stdin=subprocess.DEVNULL, process_group=0,
                                     env={**os.environ, **BUS_ENVIRONMENT})
        theirs.close()
        self.starts += 1
        deadline = time.monotonic() + timeout_s
        sent = False
        while True:
            try:  # a child that died at once (a signal to the daemon's group before it left it) closes the link
                if not sent:
                    link.send({"kind": "setup", **self.setup})
                    sent = True
                answer = link.receive(min(0.1, max(0.0, deadline - time.monotonic())))
            except LinkClosed:
                answer = {"kind": "failed", "reason": f"the bus process exited with status {self.proc.wait()}"}
            if answer is not None and answer["kind"] in ("ready", "failed"):
                break
            if time.monotonic() >= deadline:
                answer = {"kind": "failed", "reason": f"the bus process did not come up within {timeout_s:g} s"}
                break
        if answer["kind"] == "failed":
            self.stop(timeout_s=2.0)
            link.close()
            raise ConfigError(answer["reason"])
        self.where = answer["where"]
        self.link = link
        return link

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        """Wait for it to leave (it does once the link says bye or closes); kill it if it hangs."""
        if self.link is not None:
            self.link.close()
            self.link = None
        if self.proc is None:
            return
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.error("the bus process did not exit within %g s; killing it", timeout_s)
            self.proc.kill()
            self.proc.wait()
