"""A Zenoh client of the daemon: what `ufmd gains/status/cmd/watch` and tests use.

It opens a session in client mode to named endpoints (no scouting), asks with `get` and decodes
the daemon's msgpack replies.
"""

from __future__ import annotations

import getpass
import socket
import threading
import time
from typing import Any, Callable, TypeVar

import zenoh

from ufmd import messages
from ufmd.bus_config import DEFAULT_ENDPOINT, OPERATOR_PROTOCOL, Keys
from ufmd.pid import PidGains
from ufmd.zenoh_session import session_config, zenoh_error_text


T = TypeVar("T")


class ClientError(RuntimeError):
    """No answer, or an answer that is not a message."""


class AccessDenied(ClientError):
    """The daemon answers this session, but its access control lets it only read."""


def default_requester() -> str:
    return f"{getpass.getuser()}@{socket.gethostname()}"


def interruptible(call: Callable[[], T]) -> T:
    """`call()` on a helper thread, waited for in short steps: Zenoh's blocking calls (opening a
    session, waiting for a reply) hold off Python's signal handlers, so that Ctrl-C would wait
    for them to time out; here it ends the wait at once (the helper is left to the exit)."""
    outcome: list[Any] = []

    def run() -> None:
        try:
            outcome.append((True, call()))
        except BaseException as exc:  # handed over to the caller's thread as it is
            outcome.append((False, exc))

    helper = threading.Thread(target=run, name="ufmd-zenoh-call", daemon=True)
    helper.start()
    while helper.is_alive():
        helper.join(0.05)
    ok, value = outcome[0]
    if not ok:
        raise value
    return value


def _connect_failure(connect: tuple[str, ...], reason: str) -> ClientError:
    where = ", ".join(connect)
    closed = [path for path in _socket_paths(connect) if _permission_denied(path)]
    if closed:
        return AccessDenied(f"cannot connect to {', '.join(closed)}: permission denied: only members of the "
                            "operator socket's group may open it (others may read over the daemon's loopback TCP endpoint)")
    if reason.startswith("Unable to connect"):
        return ClientError(f"no daemon answers at {where}: start one (ufmd run), or name its endpoint with --connect")
    return ClientError(f"cannot connect to {where}: {reason}")


def _socket_paths(connect: tuple[str, ...]) -> list[str]:
    prefix = f"{OPERATOR_PROTOCOL}/"
    return [endpoint.removeprefix(prefix) for endpoint in connect if endpoint.startswith(prefix)]


def _permission_denied(socket_path: str) -> bool:
    """Whether the system refuses this user the unix socket (its file's or its directory's mode)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        try:
            probe.connect(socket_path)
        except PermissionError:
            return True
        except OSError:
            return False
    return False


class Client:
    def __init__(
        self,
        connect: tuple[str, ...] = (DEFAULT_ENDPOINT,),
        prefix: str = "ufm/rig1",
        zenoh_config: str = "",
        timeout_s: float = 3.0,
    ) -> None:
        self.keys = Keys(prefix)
        self.timeout_s = timeout_s
        self.endpoints = connect
        self.where = f"the endpoints of {zenoh_config}" if zenoh_config else ", ".join(connect)
        try:
            config = session_config("client", connect=connect, config_file=zenoh_config)
            self.session = interruptible(lambda: zenoh.open(config))
        except ValueError as exc:  # the configuration file
            raise ClientError(str(exc)) from None
        except Exception as exc:  # zenoh.ZError for every reason: refused, TLS, bad config
            raise _connect_failure(connect, zenoh_error_text(exc)) from None

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.session.close()

    def ask(self, key: str, payload: bytes | None = None) -> dict[str, Any]:
        """The first reply to a query on `key`, decoded."""
        def first_reply() -> zenoh.Reply | None:
            return next(iter(self.session.get(key, payload=payload, timeout=self.timeout_s)), None)

        asked_s = time.monotonic()
        reply = interruptible(first_reply)
        if reply is not None:
            if reply.ok is None:
                raise ClientError(f"{key}: error reply: {reply.err.payload.to_bytes()!r}")
            message, _ = messages.decode(reply.ok.payload.to_bytes(), max_bytes=1 << 24)
            return message
        where = self.where
        if time.monotonic() - asked_s < self.timeout_s / 2:  # Zenoh found nothing that serves the key
            if key != self.keys.status:
                self._raise_if_read_only(key)
            raise ClientError(f"{key}: no reply from {where}: nothing there serves it (another rig id? --rig names "
                              "it), or access control denies it to you")
        raise ClientError(f"{key}: no reply within {self.timeout_s:g} s from {where}: a busy daemon? "
                          "(--timeout waits longer)")

    def _raise_if_read_only(self, key: str) -> None:
        """AccessDenied when the daemon answers a status query on this session but not `key`:
        its access control drops the query, without a reply (a Zenoh ACL answers nothing)."""
        try:
            status = self.ask(self.keys.status)
        except ClientError:
            return
        operators = status.get("operator_endpoint")
        how = (f"operators connect with --connect {operators} on the daemon's machine" if operators
               else "operators need an operator's identity")
        raise AccessDenied(f"{key}: refused: this connection ({self.where}) may only read (status, gains, "
                           f"telemetry); {how}")

    def gains(self) -> dict[str, Any]:
        return self.ask(self.keys.gains)

    def set_gains(self, gains: PidGains, requester: str | None = None) -> dict[str, Any]:
        request = {"v": messages.SCHEMA_VERSION, **messages.gains_map(gains),
                   "requester": requester or default_requester()}
        return self.ask(self.keys.gains_set, messages.encode(request, "msgpack"))

    def reset_gains(self, requester: str | None = None) -> dict[str, Any]:
        request = {"v": messages.SCHEMA_VERSION, "requester": requester or default_requester()}
        return self.ask(self.keys.gains_reset, messages.encode(request, "msgpack"))

    def status(self) -> dict[str, Any]:
        return self.ask(self.keys.status)

    def command(self, name: str, arguments: dict[str, Any] | None = None, requester: str | None = None) -> dict[str, Any]:
        request = {"v": messages.SCHEMA_VERSION, **(arguments or {}), "requester": requester or default_requester()}
        return self.ask(self.keys.command(name), messages.encode(request, "msgpack"))

    def subscribe_telemetry(self, depth: int = 1024, callback: Callable[[zenoh.Sample], None] | None = None
                            ) -> zenoh.Subscriber:
        """Batches kept in a ring of `depth` for `try_recv`, or handed to `callback` on Zenoh's thread."""
        handler = callback if callback is not None else zenoh.handlers.RingChannel(depth)
        return self.session.declare_subscriber(self.keys.telemetry, handler=handler)

    @staticmethod
    def decode_sample(sample: zenoh.Sample) -> dict[str, Any]:
        message, _ = messages.decode(sample.payload.to_bytes(), max_bytes=1 << 24)
        return message


class TelemetryTally:
    """Samples received and lost (gaps in the batches' sequence numbers), and the last batch."""

    def __init__(self) -> None:
        self.next_seq: int | None = None
        self.samples = 0
        self.lost = 0
        self.batches = 0
        self.last: dict[str, Any] = {}

    def add(self, batch: dict[str, Any]) -> None:
        if self.next_seq is not None and batch["seq"] > self.next_seq:
            self.lost += batch["seq"] - self.next_seq
        self.next_seq = batch["seq"] + batch["n"]
        self.samples += batch["n"]
        self.batches += 1
        self.last = batch
