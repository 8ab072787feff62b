"""The Zenoh adapter: gains and commands in, telemetry and status out.

Isolation from the loop: every queryable uses a `RingChannel`, so Zenoh's threads only enqueue
(a flood drops the oldest requests instead of blocking Zenoh or us), and no Python callback ever
runs on a Zenoh thread. The control thread itself drains the channels with `try_recv()` in its
slack, after the cycle's write (`Bus.poll`, installed as the loop's slack task), with a budget
of requests per cycle. Requests become inbox commands applied at that same cycle boundary, so a
gain change takes effect at the start of the next cycle and its reply names that cycle.
Telemetry goes out with congestion control DROP: a slow subscriber loses batches (it sees the
gap in the sequence numbers), the loop never waits. File I/O goes to the store's worker thread.

Keys, under the prefix (default `ufm/<rig_id>`):

    telemetry       publisher: batches of samples
    status          queryable, and a publisher every status_interval_s
    gains           queryable: the active gains
    gains/set       queryable: a request to set them (a separate key, so that an access-control
                    list can let viewers read the gains and only operators set them)
    cmd/<name>      queryable: arm, start, disarm, stop, reset, reference
    alive           liveliness token
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import zenoh

from ufmd import messages
from ufmd.inbox import Arm, Command, Disarm, Reset, SetGains, SetReference, Start, Stop
from ufmd.loop import ControlLoop
from ufmd.bus_config import BusConfig, Keys
from ufmd.messages import Format, MessageError
from ufmd.pid import GainBounds, PidGains
from ufmd.reference import ReferenceConfig
from ufmd.store import IoWorker
from ufmd.typed import ConfigError, build

log = logging.getLogger("ufmd.bus")

def session_config(
    mode: str, listen: tuple[str, ...] = (), connect: tuple[str, ...] = (), config_file: str | Path = ""
) -> zenoh.Config:
    """A Zenoh configuration with multicast scouting and gossip off and named endpoints.

    With `config_file` (JSON5: TLS, access control), the file's endpoints are used as they are.
    """
    if config_file:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh reports file and parse errors as one exception type
            raise ValueError(f"{config_file}: not a usable Zenoh configuration: {exc}") from None
    else:
        config = zenoh.Config()
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    return config


class Counters:
    __slots__ = (
        "gains_accepted", "gains_rejected", "commands_accepted", "commands_rejected", "status_queries",
        "telemetry_batches", "telemetry_samples", "telemetry_lost", "publish_errors",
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
    command: Command
    fmt: Format
    audit: dict[str, Any] = field(default_factory=dict)


def _format_asked(query: zenoh.Query) -> Format:
    return "json" if query.parameters.get("format") == "json" else "msgpack"


class Bus:
    def __init__(
        self,
        config: BusConfig,
        session: zenoh.Session,
        loop: ControlLoop,
        bounds: GainBounds,
        io: IoWorker | None,
        save_gains: Callable[[PidGains, int], None] | None = None,
    ) -> None:
        self.config = config
        self.keys = Keys(config.key_prefix)
        self.session = session
        self.loop = loop
        self.bounds = bounds
        self.io = io
        self._save_gains = save_gains
        self.counters = Counters()
        self.gains_revision = 0
        self.gains_since_cycle = 0
        self._pending: list[_Pending] = []
        self._published_seq = loop.telemetry.seq
        self._status_every = max(1, round(config.status_interval_s / loop.period_s))
        self._started_s = time.monotonic()
        self._entities: list[Any] = []

    # -- set-up -----------------------------------------------------------------------------

    def declare(self) -> None:
        s, k, depth = self.session, self.keys, self.config.queue_depth
        drop = zenoh.CongestionControl.DROP
        self._telemetry = s.declare_publisher(k.telemetry, congestion_control=drop)
        self._status_pub = s.declare_publisher(k.status, congestion_control=drop)

        def ring() -> zenoh.handlers.RingChannel:
            return zenoh.handlers.RingChannel(depth)

        self._queryables = [
            (s.declare_queryable(k.gains_set, handler=ring()), self._on_gains_set),
            (s.declare_queryable(k.gains, handler=ring()), self._on_gains_get),
            (s.declare_queryable(k.commands, handler=ring()), self._on_command),
            (s.declare_queryable(k.status, handler=ring()), self._on_status_query),
        ]
        self._alive = s.liveliness().declare_token(k.alive)
        self._entities = [self._telemetry, self._status_pub, self._alive] + [q for q, _ in self._queryables]

    def close(self) -> None:
        for pending in self._pending:
            self._reply(pending.query, pending.key, messages.rejection("the daemon is stopping"), pending.fmt)
        self._pending.clear()
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # an entity already gone with its session
                log.debug("undeclare: %s", exc)
        self._entities = []

    # -- the slack task ---------------------------------------------------------------------

    def poll(self) -> None:
        """Run between cycles on the control thread: requests, then telemetry and status."""
        budget = self.config.requests_per_cycle
        for queryable, handle in self._queryables:
            while budget > 0:
                query = queryable.try_recv()
                if query is None:
                    break
                budget -= 1
                handle(query)
        if self._pending:
            self.loop.apply_inbox()  # we are at a cycle boundary: apply now, answer now
            self._finish_pending()
        telemetry = self.loop.telemetry
        if telemetry.seq - self._published_seq >= self.config.telemetry_batch:
            self._publish_telemetry()
        if self.loop.cycle_index % self._status_every == 0:
            self._publish(self._status_pub, self.status(), "msgpack")

    def _finish_pending(self) -> None:
        still: list[_Pending] = []
        for p in self._pending:
            reply = p.command.reply
            if not reply.wait(0):
                still.append(p)
                continue
            if reply.ok and isinstance(p.command, SetGains):
                self.gains_revision += 1
                self.gains_since_cycle = reply.cycle
                body = messages.gains_reply(p.command.gains, reply.cycle, self.gains_revision)
                body["t_s"] = reply.cycle * self.loop.period_s
                if self._save_gains and self.io:
                    gains, cycle = p.command.gains, reply.cycle
                    self.io.submit(lambda: self._save_gains(gains, cycle))
                self.counters.gains_accepted += 1
            else:
                body = messages.command_reply(reply.ok, reply.detail, reply.cycle, self.loop.supervisor.state.name)
                if reply.ok:
                    self.counters.commands_accepted += 1
                else:
                    self.counters.commands_rejected += 1
            self._audit({**p.audit, "result": "accepted" if reply.ok else "rejected",
                         "reason": "" if reply.ok else reply.detail, "cycle": reply.cycle})
            self._reply(p.query, p.key, body, p.fmt)
        self._pending = still

    # -- requests ---------------------------------------------------------------------------

    def _payload(self, query: zenoh.Query) -> bytes | None:
        payload = query.payload
        return None if payload is None else payload.to_bytes()

    def _on_gains_set(self, query: zenoh.Query) -> None:
        key = self.keys.gains_set
        raw = self._payload(query)
        old = messages.gains_map(self.loop.pid.gains)
        fmt: Format = "json" if raw is not None and raw.lstrip()[:1] == b"{" else _format_asked(query)
        message: dict[str, Any] = {}
        try:
            if raw is None:
                raise MessageError("gains/set needs a payload: {v, kp, ki, kd}")
            message, fmt = messages.decode(raw, self.config.max_payload_bytes)
            request = messages.parse_gains_request(message, self.bounds)
        except MessageError as exc:
            self.counters.gains_rejected += 1
            claimed = message.get("requester")
            self._audit({"key": key, "result": "rejected", "reason": str(exc), "old": old, "new": None,
                         "requester": claimed[:128] if isinstance(claimed, str) else "",
                         "payload_bytes": 0 if raw is None else len(raw)})
            self._reply(query, key, messages.rejection(str(exc), gains=old), fmt)
            return
        command = SetGains(request.gains)
        self.loop.inbox.put(command)
        self._pending.append(_Pending(query, key, command, fmt, audit={
            "key": key, "old": old, "new": messages.gains_map(request.gains), "requester": request.requester,
        }))

    def _on_gains_get(self, query: zenoh.Query) -> None:
        fmt = _format_asked(query)
        if query.payload is not None:
            body = messages.rejection(f"{self.keys.gains} is read-only: send set requests to {self.keys.gains_set}")
        else:
            body = messages.gains_reply(self.loop.pid.gains, self.gains_since_cycle, self.gains_revision)
        self._reply(query, self.keys.gains, body, fmt)

    def _on_status_query(self, query: zenoh.Query) -> None:
        self.counters.status_queries += 1
        self._reply(query, self.keys.status, self.status(), _format_asked(query))

    def _on_command(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        name = key.rsplit("/", 1)[-1]
        raw = self._payload(query)
        fmt = _format_asked(query)
        try:
            if not key.startswith(self.keys.prefix + "/cmd/") or any(c in name for c in "*$"):
                raise MessageError(f"{key}: name one command, e.g. {self.keys.command('arm')}")
            message = None
            if raw is not None:
                message, fmt = messages.decode(raw, self.config.max_payload_bytes)
            arguments, requester = messages.parse_command_request(name, message)
            command = self._command(name, arguments)
        except MessageError as exc:
            self.counters.commands_rejected += 1
            self._audit({"key": key, "result": "rejected", "reason": str(exc), "requester": ""})
            self._reply(query, key, messages.rejection(str(exc), state=self.loop.supervisor.state.name), fmt)
            return
        self.loop.inbox.put(command)
        self._pending.append(_Pending(query, key, command, fmt, audit={
            "key": key, "arguments": arguments, "requester": requester}))

    def _command(self, name: str, arguments: dict[str, Any]) -> Command:
        if name == "reference":
            try:
                reference = build(ReferenceConfig, arguments, "reference").build()
            except (ConfigError, ValueError) as exc:
                raise MessageError(str(exc)) from None
            return SetReference(reference)
        return {"arm": Arm, "start": Start, "disarm": Disarm, "stop": Stop, "reset": Reset}[name]()

    # -- output -----------------------------------------------------------------------------

    def _reply(self, query: zenoh.Query, key: str, body: dict[str, Any], fmt: Format) -> None:
        try:
            query.reply(key, messages.encode(body, fmt), encoding=messages.content_type(fmt))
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
        ring = self.loop.telemetry
        batch = ring.since(self._published_seq)
        seqs = batch["seq"]
        if len(seqs) == 0:
            return
        self.counters.telemetry_lost += int(seqs[0]) - self._published_seq
        self._published_seq = int(seqs[-1]) + 1
        body = {
            "v": messages.SCHEMA_VERSION,
            "rig": self.config.rig_id,
            "seq": int(seqs[0]),
            "n": len(seqs),
            "period_s": self.loop.period_s,
            "gains": messages.gains_map(self.loop.pid.gains),
            "gains_revision": self.gains_revision,
            "t": batch["t_s"].tolist(),
            "r": _finite_list(batch["r_rad"]),
            "y": _finite_list(batch["y_rad"]),
            "u": batch["u_volts"].tolist(),
            "accel": _finite_list(batch["accel_mps2"]),
            "state": batch["state"].tolist(),
        }
        self._publish(self._telemetry, body, "msgpack")
        self.counters.telemetry_batches += 1
        self.counters.telemetry_samples += len(seqs)

    def status(self) -> dict[str, Any]:
        loop = self.loop
        sup = loop.supervisor
        stats = loop.stats
        window = max(1, round(1.0 / loop.period_s))
        return {
            "v": messages.SCHEMA_VERSION,
            "rig": self.config.rig_id,
            "state": sup.state.name,
            "fault": sup.fault_reason,
            "fault_count": sup.fault_count,
            "cycle": loop.cycle_index,
            "t_s": loop.timebase.now_s,
            "period_s": loop.period_s,
            "reference": loop.reference.name,
            "gains": messages.gains_map(loop.pid.gains),
            "gains_revision": self.gains_revision,
            "loop": {"cycles": stats.cycles, "overruns": stats.overruns, "missed_periods": stats.missed_periods,
                     **{k: _finite(v) for k, v in stats.percentiles_us(window).items()}},
            "bus": self.counters.as_map(),
            "io": {"dropped": self.io.dropped if self.io else 0, "failures": self.io.failures if self.io else 0},
            "uptime_s": time.monotonic() - self._started_s,
        }

    def _audit(self, record: dict[str, Any]) -> None:
        if self.io is None:
            return
        record = {"unix_s": time.time(), "cycle": self.loop.cycle_index, **record}
        self.io.audit(record)


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _finite_list(values: Any) -> list[float | None]:
    """NaN (no reference or no reading in that cycle) travels as nil/null, which JSON can carry."""
    return [v if v == v else None for v in values.tolist()]
