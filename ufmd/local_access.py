"""Who may act locally: the operator socket, a Zenoh unix-socket endpoint whose file only the
operator group may open, and the access-control list that gives operator rights (set and reset
the gains, commands) to sessions over that socket alone; over TCP on loopback a session may
only read (status, gains, telemetry).

The operating system decides who reaches the socket (the file's group and mode 0660), so the
right cannot be claimed. Zenoh does not tell the daemon which session sent a query, so the
`requester` in the audit log is still what the client says; next to it the audit names the
users the kernel says are connected to the socket (`socket_users`): over the socket alone, the
request came from one of them.
"""

from __future__ import annotations

import json
import os
import pwd
import socket
import struct
from pathlib import Path
from typing import Any

import zenoh

from ufmd.bus_config import OPERATOR_PROTOCOL, BusConfig, Keys

SOCKET_MODE = 0o660
_PEER_CREDENTIALS = struct.Struct("3i")  # struct ucred: pid, uid, gid


def access_control(keys: Keys) -> dict[str, Any]:
    """Default deny; reading for loopback TCP and the operator socket, operating for the socket."""
    reads = ["query", "declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"]
    answers = ["put", "reply", "liveliness_token", "declare_queryable"]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "read", "permission": "allow", "flows": ["ingress"], "messages": reads,
             "key_exprs": [keys.status, keys.gains, keys.telemetry, keys.alive]},
            {"id": "answer", "permission": "allow", "flows": ["egress"], "messages": answers,
             "key_exprs": [f"{keys.prefix}/**"]},
            {"id": "operate", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
             "key_exprs": [keys.gains_set, keys.gains_reset, keys.commands]},
        ],
        "subjects": [
            {"id": "operators", "link_protocols": [OPERATOR_PROTOCOL]},
            {"id": "viewers", "link_protocols": ["tcp"], "interfaces": ["lo"]},
        ],
        "policies": [
            {"rules": ["read", "answer", "operate"], "subjects": ["operators"]},
            {"rules": ["read", "answer"], "subjects": ["viewers"]},
        ],
    }


def add_operator_socket(config: zenoh.Config, bus_config: BusConfig) -> None:
    """The operator socket's endpoint added to those `config` listens on, and this module's
    access-control list unless `config` (a Zenoh file) enables one of its own."""
    listen = json.loads(config.get_json("listen/endpoints"))
    if isinstance(listen, dict):  # Zenoh's default: endpoints by mode
        listen = listen.get("peer", [])
    config.insert_json5("listen/endpoints", json.dumps([*listen, bus_config.operator_endpoint]))
    if json.loads(config.get_json("access_control/enabled")) is not True:
        config.insert_json5("access_control", json.dumps(access_control(Keys(bus_config.key_prefix))))


def grant_socket(bus_config: BusConfig) -> None:
    """The socket file, made by Zenoh as the session opened (with the process's umask: under
    the unit's 0077 no one else could open it until now), opened to its group with mode 0660.
    Its group comes from its directory's (setgid, systemd/ufmd.tmpfiles): the unit's system-call
    filter forbids chown, which only serves where that is not set up."""
    path = Path(bus_config.operator_socket)
    try:
        gid = bus_config.operator_gid()
        if gid is not None:
            if path.stat().st_gid != gid:
                os.chown(path, -1, gid)
        os.chmod(path, SOCKET_MODE)
    except OSError as exc:
        raise ValueError(
            f"[bus] operator_socket {path}: cannot give it to group {bus_config.operator_group!r} with mode "
            f"{SOCKET_MODE:o}: {exc.strerror} (give its directory to that group with the setgid bit, as "
            "systemd/ufmd.tmpfiles does for /run/ufmd)"
        ) from None


def socket_users(socket_path: str) -> list[str]:
    """The users connected to the operator socket now, by the kernel's peer credentials
    (SO_PEERCRED) of the connections this process (Zenoh) accepted on it."""
    uids = set()
    for fd in _socket_fds():
        try:
            with socket.socket(fileno=os.dup(fd)) as connection:
                if (connection.family != socket.AF_UNIX or connection.getsockname() != socket_path
                        or connection.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN)):
                    continue
                credentials = connection.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _PEER_CREDENTIALS.size)
        except OSError:  # closed meanwhile
            continue
        uids.add(_PEER_CREDENTIALS.unpack(credentials)[1])
    return sorted(_user_name(uid) for uid in uids)


def _socket_fds() -> list[int]:
    fds = []
    for name in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{name}").startswith("socket:"):
                fds.append(int(name))
        except OSError:  # the listing's own descriptor, or one closed meanwhile
            continue
    return fds


def _user_name(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return f"uid {uid}"
