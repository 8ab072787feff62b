"""The Zenoh interface's configuration and key expressions: what the daemon, its bus and its
clients agree on, with no Zenoh in it (a module that only needs the names imports this one)."""

from __future__ import annotations

import grp
import re
import socket
from dataclasses import dataclass

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
OPERATOR_PROTOCOL = "unixsock-stream"
_ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/\S+")


def endpoint(text: str) -> str:
    """A Zenoh endpoint as an option gives it, checked for its form (`tcp/127.0.0.1:7447`)."""
    if not _ENDPOINT.fullmatch(text):
        raise ValueError(f"'{text}': expected an endpoint <protocol>/<address>, e.g. {DEFAULT_ENDPOINT}")
    return text


def free_loopback_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 whose port was free a moment ago: for a daemon that the
    caller starts itself (the soak, the demo), never the rig's configured one."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


@dataclass(frozen=True)
class BusConfig:
    enabled: bool = True
    rig_id: str = "rig1"
    prefix: str = ""  # default: ufm/<rig_id>
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    zenoh_config: str = ""  # a Zenoh JSON5 file (TLS, access control); its endpoints replace `listen`
    operator_socket: str = ""  # a unix socket for operators (ufmd.local_access); "" : loopback operates
    operator_group: str = ""  # the group (name or number) that may open it; "": its directory's
    telemetry_batch: int = 10  # samples per telemetry message
    status_interval_s: float = 1.0
    max_payload_bytes: int = 4096
    requests_per_cycle: int = 16  # the most requests handled in one cycle's slack
    queue_depth: int = 256  # requests waiting to be served; beyond it new ones are refused (busy)

    def __post_init__(self) -> None:
        if not self.rig_id or "/" in self.rig_id or any(c in self.rig_id for c in "*$?#"):
            raise ValueError(f"rig_id = {self.rig_id!r}: expected a non-empty name without / * $ ? #")
        for name in ("telemetry_batch", "max_payload_bytes", "requests_per_cycle", "queue_depth"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected >= 1")
        if self.operator_socket and not self.operator_socket.startswith("/"):
            raise ValueError(f"operator_socket = {self.operator_socket!r}: expected an absolute path")
        if self.operator_group and not self.operator_socket:
            raise ValueError(f"operator_group = {self.operator_group!r}: needs operator_socket")
        if not self.status_interval_s > 0:
            raise ValueError(f"status_interval_s = {self.status_interval_s!r}: expected > 0")

    @property
    def key_prefix(self) -> str:
        return self.prefix or f"ufm/{self.rig_id}"

    def operator_gid(self) -> int | None:
        """The operator group's id on this machine (by name or number: `ufmd-operators`,
        `4242`); None without one (the socket takes its directory's group)."""
        group = self.operator_group
        if not group:
            return None
        if group.isdigit():
            return int(group)
        try:
            return grp.getgrnam(group).gr_gid
        except KeyError:
            raise ValueError(f"[bus] operator_group = {group!r}: no such group on this machine") from None

    @property
    def operator_endpoint(self) -> str:
        """The operator socket as a client names it (`--connect`); "" without one."""
        return f"{OPERATOR_PROTOCOL}/{self.operator_socket}" if self.operator_socket else ""


@dataclass(frozen=True)
class Keys:
    prefix: str

    @property
    def telemetry(self) -> str:
        return f"{self.prefix}/telemetry"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def gains(self) -> str:
        return f"{self.prefix}/gains"

    @property
    def gains_set(self) -> str:
        return f"{self.prefix}/gains/set"

    @property
    def gains_reset(self) -> str:
        return f"{self.prefix}/gains/reset"

    @property
    def commands(self) -> str:
        return f"{self.prefix}/cmd/*"

    def command(self, name: str) -> str:
        return f"{self.prefix}/cmd/{name}"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"
