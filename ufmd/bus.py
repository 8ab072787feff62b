"""The Zenoh adapter, in the bus process: gains and commands in, telemetry and status out.

It runs in a process of its own (ufmd.bus_link says why), and does its work on one thread:
Zenoh's threads only hand each query over (a bounded queue: a flood beyond it is refused, not
queued without end) and wake it; `step` waits for a query, a message from the control process or
the time of the next telemetry batch, whichever comes first, and serves them. Requests are validated here and passed on only
when valid; the control loop applies them at a cycle boundary and its reply names that cycle.
Telemetry goes out with congestion control DROP: a slow subscriber loses batches (it sees the
gap in the sequence numbers), nobody waits. A change of state (a fault, a command) is published
at once, in status and telemetry, with the reason. The audit log of every request, accepted or
not, is written from here by an I/O thread, and a request is answered only once its record is on
disk (a full queue of records holds the bus back: no record is dropped); every rejection and
every change of the gains is in the daemon's log too (a flood of rejections counted, not
repeated: ufmd.log_budget). Every request gets an answer, a bug met while serving one included.

Keys, under the prefix (default `ufm/<rig_id>`):

    telemetry       publisher: batches of samples, the fields of ufmd.telemetry_schema
    status          queryable, and a publisher every status_interval_s and at each change of state
    gains           queryable: the active gains
    gains/set       queryable: a request to set them (a separate key, so that an access-control
                    list can let viewers read the gains and only operators set them)
    gains/reset     queryable: a request to go back to the configured gains (judged as a set)
    cmd/<name>      queryable: arm, start, disarm, stop, reset, reference, experiment, record
    alive           liveliness token
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import os
import select
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import zenoh

from ufmd import messages
from ufmd.bus_config import BusConfig, Keys
from ufmd.excitation import ExperimentJudge
from ufmd.link import Link
from ufmd.log_budget import LogBudget
from ufmd.messages import Format, MessageError
from ufmd.pid import GainBounds, PidGains
from ufmd.predict import LATE, SKIPPED, Prediction, PredictionWorker
from ufmd.reference import ExperimentConfig
from ufmd.states import STATE_NAMES
from ufmd.store import IoWorker, Saving
from ufmd.telemetry import TelemetryRing
from ufmd.telemetry_schema import FIELDS, TELEMETRY_VERSION

log = logging.getLogger("ufmd.bus")

RECHECK_S = 0.001  # after a change of state, how soon the ring is looked at again for its sample
REPLY_TIMEOUT_S = 5.0  # a request the control loop has not answered by then is answered for it
PREDICTION_WAIT_S = 1.0  # how long an applied gain set's reply waits for its prediction
AUDIT_WAIT_S = 5.0  # at the end, how long a reply waits for its audit record
MAX_BATCH = 1000  # samples in one telemetry message at most


class Counters:
    __slots__ = (
        "gains_accepted", "gains_rejected", "commands_accepted", "commands_rejected", "status_queries",
        "telemetry_batches", "telemetry_samples", "telemetry_lost", "publish_errors", "unanswered", "refused_busy",
        "audit_failures",
    )

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0)

    def as_map(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.__slots__}


@dataclass
class _Pending:
    query: zenoh.Query
    key: str
    fmt: Format
    sent_s: float
    gains: PidGains | None = None  # a gains request; None for a command
    prediction: Prediction | None = Prediction()  # what the model says of requested gains; None: still running
    reply: dict[str, Any] | None = None  # the control loop's, once it came
    replied_s: float = 0.0  # when it came
    audit: dict[str, Any] = field(default_factory=dict)
    reset: bool = False  # a gains reset: back to the configured gains


@dataclass(frozen=True)
class _Answer:
    """A reply that goes once its audit record is on disk."""

    saving: Saving
    query: zenoh.Query
    key: str
    body: dict[str, Any]
    fmt: Format


def _format_asked(query: zenoh.Query) -> Format:
    return "json" if query.parameters.get("format") == "json" else "msgpack"


def _reply_format(raw: bytes | None, query: zenoh.Query) -> Format:
    """JSON for a payload that looks like JSON, even malformed (its sender reads JSON), else as asked."""
    return "json" if raw is not None and raw.lstrip()[:1] == b"{" else _format_asked(query)


class Bus:
    def __init__(
        self,
        config: BusConfig,
        session: zenoh.Session,
        link: Link,
        ring: TelemetryRing,
        bounds: GainBounds,
        status: dict[str, Any],
        audit: IoWorker | None = None,
        predictions: PredictionWorker | None = None,
        configured: PidGains | None = None,
        gains_origin: str = "",
        socket_users: Callable[[], list[str]] | None = None,
        experiment_judge: ExperimentJudge | None = None,
    ) -> None:
        """`status`: the control process's first snapshot (ufmd.daemon.status_snapshot);
        `predictions`: the worker that runs requested gains on the simulated twin; `configured`:
        the gains a reset returns to (default: the first active ones); `gains_origin`: where the
        first active gains came from; `socket_users`: who is connected to the operator socket
        (ufmd.local_access), for the audit; `experiment_judge`: what refuses an experiment
        before it reaches the loop (its model's prediction)."""
        self.config = config
        self.keys = Keys(config.key_prefix)
        self.session = session
        self.link = link
        self.ring = ring
        self.bounds = bounds
        self.audit_io = audit
        self.predictions = predictions
        self.counters = Counters()
        self.status_snapshot = status
        self.configured = configured or PidGains(**status["gains"])
        self.gains_origin = gains_origin or "configured"
        self.socket_users = socket_users
        self.experiment_judge = experiment_judge
        self.gains_file = audit.store.gains_path if audit is not None else None
        self._fresh: dict[str, Any] = {}  # fields state changes and replies set since the last snapshot
        self._changes: int = status["changes"]  # the loop's count of changes they reflect
        self.period_s: float = status["period_s"]
        self._gains_by_revision = {status["gains_revision"]: status["gains"]}
        self._pending: dict[int, _Pending] = {}
        self._ids = itertools.count(1)
        self._published_seq = ring.seq
        self._published_state = STATE_NAMES.index(status["state"])
        self._started_s = time.monotonic()
        self._entities: list[Any] = []
        self._arrived: collections.deque[tuple[Callable[[zenoh.Query], None], zenoh.Query]] = collections.deque()
        self._unaudited: collections.deque[_Answer] = collections.deque()  # replies waiting for their audit record
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._batch_s = config.telemetry_batch * self.period_s
        self._next_wait_s = self._batch_s
        self._log = LogBudget(log)
        self._refused_busy_logged = 0
        self.stopped = False

    # -- set-up -----------------------------------------------------------------------------

    def declare(self) -> None:
        s, k, depth = self.session, self.keys, self.config.queue_depth
        drop = zenoh.CongestionControl.DROP
        self._telemetry = s.declare_publisher(k.telemetry, congestion_control=drop)
        self._status_pub = s.declare_publisher(k.status, congestion_control=drop)

        self._queryables = [
            s.declare_queryable(key, self._arrival(handle, depth))
            for key, handle in ((k.gains_set, self._on_gains_set), (k.gains_reset, self._on_gains_reset),
                                (k.gains, self._on_gains_get),
                                (k.commands, self._on_command), (k.status, self._on_status_query))
        ]
        self._alive = s.liveliness().declare_token(k.alive)
        self._entities = [self._telemetry, self._status_pub, self._alive] + self._queryables

    def _arrival(self, handle: Callable[[zenoh.Query], None], depth: int) -> Callable[[zenoh.Query], None]:
        """The callback Zenoh's threads run for a query: queue it for `step` and wake it."""

        def arrived(query: zenoh.Query) -> None:
            if len(self._arrived) >= depth:
                self.counters.refused_busy += 1
                key = str(query.key_expr)
                self._refuse_at_once(query, key, f"the daemon's bus has {depth} requests waiting; try again",
                                     _format_asked(query))
                return
            self._arrived.append((handle, query))
            self.wake()

        return arrived

    def wake(self) -> None:
        """Make `step` look now (any thread may call it)."""
        try:
            os.write(self._wake_w, b"\0")
        except BlockingIOError:  # already a byte or more waiting: it wakes anyway
            pass

    def close(self) -> None:
        for entity in reversed(self._entities):  # first, so that no query arrives after those answered below
            try:
                entity.undeclare()
            except Exception as exc:  # an entity already gone with its session
                log.debug("undeclare: %s", exc)
        self._entities = []
        while self._arrived:
            _, query = self._arrived.popleft()
            self._reply(query, str(query.key_expr), messages.rejection("the daemon is stopping"), _format_asked(query))
        for request_id, pending in list(self._pending.items()):
            if pending.reply is not None:  # applied: only its prediction is missing
                pending.prediction = pending.prediction or LATE
                self._answer(request_id)
                continue
            del self._pending[request_id]
            if self.stopped:  # the control process answered all it had taken before it said goodbye
                self._answer_for_the_loop(pending, "the daemon is stopping; not applied")
            else:
                self._answer_for_the_loop(pending, "the control process ended before it answered: the request may or "
                                          "may not have been applied; ask for the status", "unknown")
        deadline = time.monotonic() + AUDIT_WAIT_S
        for answer in self._unaudited:  # their changes are made: the replies say so, once recorded
            answer.saving.wait(max(0.0, deadline - time.monotonic()))
        self._send_audited()
        self._log_refused_busy()
        self._log.flush(everything=True)

    # -- the work -----------------------------------------------------------------------------

    def step(self) -> None:
        """Wait for a query, the control process or the next telemetry batch; serve what waits."""
        readable, _, _ = select.select([self.link.socket, self._wake_r], [], [], self._next_wait_s)
        self._next_wait_s = self._batch_s
        if self._wake_r in readable:
            try:
                os.read(self._wake_r, 4096)
            except BlockingIOError:
                pass
        message = self.link.receive_nowait()
        while message is not None:
            self._from_control(message)
            message = self.link.receive_nowait()
        while self._arrived:
            handle, query = self._arrived.popleft()
            try:
                handle(query)
            except Exception as exc:  # a request must never take the bus down
                self._failed(query, exc)
        if self.predictions is not None:
            self._predicted(self.predictions.done())
        self._send_audited()
        self._publish_telemetry()
        self._expire()
        self._log_refused_busy()
        self._log.flush()

    def _failed(self, query: zenoh.Query, exc: Exception) -> None:
        """A bug met while serving a request: the asker still gets an answer, the audit a record
        and the log the traceback (the first few of each type in a window; then a count)."""
        key = str(query.key_expr)
        self._log.log(f"{key} internal {type(exc).__name__}", logging.ERROR, "request on %s failed", key,
                      exc_info=exc)
        self._pending = {i: p for i, p in self._pending.items() if p.query is not query}
        reason = f"internal error: {type(exc).__name__} (in the daemon's log); the request was not applied"
        self._refuse_at_once(query, key, reason, _reply_format(self._payload(query), query))

    def _refuse_at_once(self, query: zenoh.Query, key: str, reason: str, fmt: Format) -> None:
        """A refusal that cannot wait for its audit record (in Zenoh's threads, or after a bug):
        the record is queued, the answer goes now."""
        if self._audited(key):
            self._keep({"key": key, "result": "rejected", "reason": reason, "requester": ""})
        self._reply(query, key, messages.rejection(reason), fmt)

    def _audited(self, key: str) -> bool:
        """Requests that may change something are audited; reads (gains, status) are not."""
        return key not in (self.keys.gains, self.keys.status)

    def _log_refused_busy(self) -> None:
        """Requests refused in Zenoh's threads (the queue was full), logged from this one."""
        refused = self.counters.refused_busy - self._refused_busy_logged
        if refused:
            self._refused_busy_logged += refused
            self._log.log("busy", logging.WARNING, "%d request(s) refused: the bus's queue was full", refused)

    def _from_control(self, message: dict[str, Any]) -> None:
        kind = message["kind"]
        if kind == "status":
            snapshot = {k: v for k, v in message.items() if k != "kind"}
            if snapshot["changes"] < self._changes:  # built before the latest change: keep what it says
                snapshot.update(self._fresh)
            else:
                self._fresh, self._changes = {}, snapshot["changes"]
            self.status_snapshot = snapshot
            self._gains_by_revision.setdefault(snapshot["gains_revision"], snapshot["gains"])
            self._publish(self._status_pub, self.status(), "msgpack")
        elif kind == "state":
            self._changed(message["changes"], state=message["state"], fault=message["fault"],
                          fault_count=message["fault_count"], output_volts=message["output_volts"])
            self._publish(self._status_pub, self.status(), "msgpack")
            self._next_wait_s = RECHECK_S  # its sample follows in the ring within microseconds
        elif kind == "reply":
            self._finish(message)
        elif kind == "bye":
            self.stopped = True

    # -- requests ---------------------------------------------------------------------------

    def _payload(self, query: zenoh.Query) -> bytes | None:
        payload = query.payload
        return None if payload is None else payload.to_bytes()

    def _active_gains(self) -> dict[str, float]:
        return self.status_snapshot["gains"]

    def _on_gains_set(self, query: zenoh.Query) -> None:
        def parse(message: dict[str, Any] | None) -> messages.GainsRequest:
            if message is None:
                raise MessageError("gains/set needs a payload: {v, kp, ki, kd}")
            return messages.parse_gains_request(message, self.bounds)

        self._on_gains_request(query, self.keys.gains_set, parse)

    def _on_gains_reset(self, query: zenoh.Query) -> None:
        self._on_gains_request(query, self.keys.gains_reset,
                               lambda message: messages.parse_gains_reset(message, self.configured, self.bounds))

    def _on_gains_request(
        self, query: zenoh.Query, key: str, parse: Callable[[dict[str, Any] | None], messages.GainsRequest],
    ) -> None:
        """Set and reset alike: decoded, judged, audited, predicted, forwarded to the loop."""
        raw = self._payload(query)
        old = self._active_gains()
        fmt = _reply_format(raw, query)
        message: dict[str, Any] = {}
        try:
            if raw is not None:
                message, fmt = messages.decode(raw, self.config.max_payload_bytes)
            request = parse(message if raw is not None else None)
        except MessageError as exc:
            self.counters.gains_rejected += 1
            claimed = message.get("requester")
            self._audit_and_reply({"key": key, "result": "rejected", "reason": str(exc), "old": old, "new": None,
                                   "requester": claimed[:128] if isinstance(claimed, str) else "",
                                   "payload_bytes": 0 if raw is None else len(raw)},
                                  query, key, messages.rejection(str(exc), gains=old), fmt)
            return
        gains = request.gains
        pending = _Pending(query, key, fmt, time.monotonic(), gains=gains, prediction=self._prediction(gains), audit={
            "key": key, "old": old, "new": messages.gains_map(gains), "requester": request.requester,
            "payload_bytes": 0 if raw is None else len(raw)}, reset=request.reset)
        self._forward(pending, messages.gains_command(gains, request.requester, request.reset))

    def _prediction(self, gains: PidGains) -> Prediction | None:
        """The prediction if known (or none is made), None once one is under way."""
        worker = self.predictions
        if worker is None:
            return Prediction(note="no prediction: [daemon] predict_gains = false")
        known = worker.lookup(gains)
        if known is not None:
            return known
        return None if worker.submit(gains) else SKIPPED

    def _predicted(self, results: list[tuple[PidGains, Prediction]]) -> None:
        for gains, prediction in results:
            for request_id, pending in list(self._pending.items()):
                if pending.gains == gains and pending.prediction is None:
                    pending.prediction = prediction
                    if pending.reply is not None:
                        self._answer(request_id)

    def _on_gains_get(self, query: zenoh.Query) -> None:
        fmt = _reply_format(self._payload(query), query)
        if query.payload is not None:
            body = messages.rejection(f"{self.keys.gains} is read-only: send set requests to {self.keys.gains_set}")
        else:
            s = self.status_snapshot
            body = {"v": messages.SCHEMA_VERSION, "ok": True, "gains": s["gains"], "cycle": s["gains_since_cycle"],
                    "revision": s["gains_revision"], "origin": self.gains_origin,
                    "configured": messages.gains_map(self.configured)}
        self._reply(query, self.keys.gains, body, fmt)

    def _on_status_query(self, query: zenoh.Query) -> None:
        self.counters.status_queries += 1
        self._reply(query, self.keys.status, self.status(), _format_asked(query))

    def _on_command(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        name = key.rsplit("/", 1)[-1]
        raw = self._payload(query)
        fmt = _reply_format(raw, query)
        try:
            if not key.startswith(self.keys.prefix + "/cmd/") or any(c in name for c in "*$"):
                raise MessageError(f"{key}: name one command, e.g. {self.keys.command('arm')}")
            message = None
            if raw is not None:
                message, fmt = messages.decode(raw, self.config.max_payload_bytes)
            arguments, requester = messages.parse_command_request(name, message)
            request = messages.command_request(name, arguments, requester)
            if name == "experiment":
                self._judge_experiment(ExperimentConfig(**request["experiment"]))
        except MessageError as exc:
            self.counters.commands_rejected += 1
            self._audit_and_reply({"key": key, "result": "rejected", "reason": str(exc), "requester": ""},
                                  query, key, messages.rejection(str(exc), state=self.status_snapshot["state"]), fmt)
            return
        pending = _Pending(query, key, fmt, time.monotonic(), audit={
            "key": key, "arguments": request.get(name, {}), "requester": requester})
        self._forward(pending, request)

    def _judge_experiment(self, experiment: ExperimentConfig) -> None:
        """Refuse (MessageError) an experiment the output limits or the twin's model refuse, from
        the hub angle the ring holds last, before it reaches the loop."""
        if self.experiment_judge is None or experiment.kind == "none":
            return
        refused = self.experiment_judge(experiment, self._hub_angle_rad())
        if refused is not None:
            raise MessageError(refused)

    def _hub_angle_rad(self) -> float:
        """The last hub angle measured in the ring's last second (a cycle without a sample has
        none); NaN when there is none."""
        recent = max(1, round(1.0 / self.period_s))
        angles = self.ring.since(max(0, self.ring.seq - recent))["y_rad"]
        finite = angles[np.isfinite(angles)]
        return float(finite[-1]) if len(finite) else math.nan

    def _forward(self, pending: _Pending, request: dict[str, Any]) -> None:
        request_id = next(self._ids)
        self._pending[request_id] = pending
        if not self.link.send({"kind": "request", "id": request_id, **request}):
            del self._pending[request_id]
            self._answer_for_the_loop(pending, "the control loop's inbox is full; try again")

    def _finish(self, reply: dict[str, Any]) -> None:
        """The control loop's reply: answer now, or once the prediction is in too."""
        pending = self._pending.get(reply["id"])
        if pending is None:
            return
        pending.reply = reply
        pending.replied_s = time.monotonic()
        self._changed(reply["changes"], state=reply["state"], reference=reply["reference"])  # fresh at once
        if reply["ok"] and pending.gains is not None:
            revision = reply["gains_revision"]
            self._gains_by_revision[revision] = messages.gains_map(pending.gains)
            while len(self._gains_by_revision) > 64:
                self._gains_by_revision.pop(next(iter(self._gains_by_revision)))
            self._changed(reply["changes"], gains=messages.gains_map(pending.gains), gains_revision=revision,
                          gains_since_cycle=reply["cycle"])
            by = pending.audit.get("requester") or "?"
            when = time.strftime("%Y-%m-%d %H:%M:%S")
            what = "reset to the configured gains" if pending.reset else "set"
            self.gains_origin = f"{what} {when} by {by}"
        if pending.prediction is not None:
            self._answer(reply["id"])

    def _changed(self, changes: int, **fields: Any) -> None:
        """Fields a change of the loop set (a state message, a reply): newer than any snapshot
        built before that change."""
        self.status_snapshot.update(fields)
        self._fresh.update(fields)
        self._changes = max(self._changes, changes)

    def _answer(self, request_id: int) -> None:
        pending = self._pending.pop(request_id)
        reply = pending.reply
        assert reply is not None and pending.prediction is not None
        warning = pending.prediction.warning
        ok = reply["ok"]
        if ok and pending.gains is not None:
            body = messages.gains_reply(pending.gains, reply["cycle"], reply["gains_revision"])
            body["t_s"] = reply["cycle"] * self.period_s
            body["prediction"] = pending.prediction.note
            body["reset"] = pending.reset
            body["saved_to"] = "" if self.gains_file is None else str(self.gains_file)
            if warning:
                body["warning"] = warning
            self.counters.gains_accepted += 1
        else:
            body = messages.command_reply(ok, reply["detail"], reply["cycle"], reply["state"])
            if "run" in reply:  # a recording's: the run it started or finished
                body["run"] = reply["run"]
            if not ok:
                body["reason"] = reply["detail"]
                if pending.gains is not None:
                    body["gains"] = self._active_gains()
            counter = "commands_accepted" if ok else ("gains_rejected" if pending.gains else "commands_rejected")
            setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        result = "accepted" if ok else "rejected"
        if reply.get("in_doubt"):  # the daemon stopped as the gains were being saved
            body["in_doubt"] = True
            result = "unknown"
        self._audit_and_reply({**pending.audit, "result": result, "reason": "" if ok else reply["detail"],
                               "warning": warning, "cycle": reply["cycle"]}, pending.query, pending.key, body, pending.fmt)

    def _expire(self) -> None:
        if not self._pending:
            return
        now = time.monotonic()
        for request_id, pending in list(self._pending.items()):
            if pending.reply is not None:
                if now - pending.replied_s > PREDICTION_WAIT_S:  # applied; only the prediction is late
                    pending.prediction = LATE
                    self._answer(request_id)
            elif now - pending.sent_s > REPLY_TIMEOUT_S:
                del self._pending[request_id]
                self._answer_for_the_loop(pending, f"no answer from the control loop within {REPLY_TIMEOUT_S:g} s: "
                                          "the request may or may not have been applied; ask for the status", "unknown")

    def _answer_for_the_loop(self, pending: _Pending, reason: str, result: str = "rejected") -> None:
        self.counters.unanswered += 1
        body = messages.rejection(reason, state=self.status_snapshot["state"])
        if result == "unknown":
            body["in_doubt"] = True
        self._audit_and_reply({**pending.audit, "result": result, "reason": reason}, pending.query, pending.key,
                              body, pending.fmt)

    # -- output -----------------------------------------------------------------------------

    def _reply(self, query: zenoh.Query, key: str, body: dict[str, Any], fmt: Format) -> None:
        try:
            payload = messages.encode(body, fmt)
        except (ValueError, TypeError, OverflowError) as exc:  # a bug (a NaN for JSON, say); still an answer
            self._log.log(f"{key} unencodable reply", logging.ERROR, "reply on %s cannot be encoded in %s: %s", key,
                          fmt, exc)
            payload = messages.encode(messages.rejection(
                f"internal error: the reply cannot be encoded in {fmt} ({type(exc).__name__}); ask for the status"), fmt)
        try:
            query.reply(key, payload, encoding=messages.content_type(fmt))
        except Exception as exc:  # the querier may be gone; nothing to do but count it
            self.counters.publish_errors += 1
            log.debug("reply on %s failed: %s", key, exc)
        finally:
            query.drop()

    def _publish(self, publisher: zenoh.Publisher, body: dict[str, Any], fmt: Format) -> None:
        try:
            publisher.put(messages.encode(body, fmt), encoding=messages.content_type(fmt))
        except Exception as exc:
            self.counters.publish_errors += 1
            log.debug("publish failed: %s", exc)

    def _publish_telemetry(self) -> None:
        ring = self.ring
        waiting = ring.seq - self._published_seq
        if waiting <= 0:
            return
        batch = ring.since(max(self._published_seq, ring.seq - MAX_BATCH))
        seqs = batch["seq"]
        if len(seqs) == 0:
            return
        states = batch["state"]
        changed = bool((states != self._published_state).any())
        if len(seqs) < self.config.telemetry_batch and not changed:
            return
        if changed:  # the control process said why before it pushed the sample: read it now
            message = self.link.receive_nowait()
            while message is not None:
                self._from_control(message)
                message = self.link.receive_nowait()
        self.counters.telemetry_lost += int(seqs[0]) - self._published_seq
        self._published_seq = int(seqs[-1]) + 1
        self._published_state = int(states[-1])
        revision = int(batch["gains_revision"][-1])
        body = {
            "v": messages.SCHEMA_VERSION,
            "rig": self.config.rig_id,
            "seq": int(seqs[0]),
            "n": len(seqs),
            "period_s": self.period_s,
            "gains": self._gains_by_revision.get(revision, self._active_gains()),
            "gains_revision": revision,
            "telemetry_v": TELEMETRY_VERSION,
            **{f.wire: _finite_list(batch[f.name]) if f.is_float else batch[f.name].tolist() for f in FIELDS},
            "fault": self.status_snapshot["fault"],
        }
        self._publish(self._telemetry, body, "msgpack")
        self.counters.telemetry_batches += 1
        self.counters.telemetry_samples += len(seqs)

    def status(self) -> dict[str, Any]:
        return {
            "v": messages.SCHEMA_VERSION,
            "rig": self.config.rig_id,
            **self.status_snapshot,
            "gains_origin": self.gains_origin,
            "configured_gains": messages.gains_map(self.configured),
            "bus": self.counters.as_map(),
            "uptime_s": time.monotonic() - self._started_s,
            **({"operator_endpoint": self.config.operator_endpoint} if self.config.operator_socket else {}),
        }

    def _audit_and_reply(self, record: dict[str, Any], query: zenoh.Query, key: str, body: dict[str, Any],
                         fmt: Format) -> None:
        """Log and audit a request, and reply once its record is on disk."""
        if self.socket_users is not None:
            record["operator_socket_users"] = self.socket_users()
        self._log_request(record)
        saving = self._keep(record)
        if saving is None:
            self._reply(query, key, body, fmt)
            return
        self._unaudited.append(_Answer(saving, query, key, body, fmt))

    def _send_audited(self) -> None:
        """The replies whose audit record is written (or failed: the reply then says so), in order."""
        waiting = self._unaudited
        while waiting and waiting[0].saving.done():
            answer = waiting.popleft()
            if answer.saving.error:
                self.counters.audit_failures += 1
                answer.body["audit_error"] = f"the audit record was not saved: {answer.saving.error}"
            self._reply(answer.query, answer.key, answer.body, answer.fmt)

    def _keep(self, record: dict[str, Any]) -> Saving | None:
        """Queue the request's audit record (any thread may call it: the worker's queue is its
        lock); `_audit_and_reply` waits for it before it answers, `_refuse_at_once` does not."""
        if self.audit_io is None:
            return None
        return self.audit_io.audit({"unix_s": time.time(), "cycle": self.status_snapshot["cycle"], **record})

    def _log_request(self, record: dict[str, Any]) -> None:
        """The daemon's log line of an audited request: every refusal (a flood of them counted,
        not repeated), and every change of the gains (accepted commands are logged by the
        control process, as the changes of state they make)."""
        asked = f"{record['key']} from {record.get('requester') or '?'}"
        if "operator_socket_users" in record:
            asked += f" (operator socket: {', '.join(record['operator_socket_users']) or 'nobody connected'})"
        if record["result"] != "accepted":
            self._log.log(f"{record['key']} {record['result']}", logging.WARNING, "%s %s: %s", asked,
                          record["result"], record["reason"])
        elif record.get("new"):
            new = record["new"]
            log.info("%s accepted: Kp=%g Ki=%g Kd=%g", asked, new["kp"], new["ki"], new["kd"])


def _finite_list(values: Any) -> list[float | None]:
    """NaN (no reference or no reading in that cycle) travels as nil/null, which JSON can carry."""
    return [v if v == v else None for v in values.tolist()]
