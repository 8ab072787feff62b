"""What a process of the shipped unit may do: run by tests/test_systemd_container.py as an
`ExecStartPost=` added to systemd/ufmd.service by a drop-in, so with the unit's own user,
capabilities and sandbox, beside the daemon. One line per attempt, `probe: WHAT: allowed` or
`probe: WHAT: refused (ERRNO)`, for the journal; it always exits 0 (a failing ExecStartPost=
would fail the unit).

    unit_probe.py WRITABLE_ELSEWHERE NON_LOOPBACK_HOST:PORT

WRITABLE_ELSEWHERE is a directory outside the state directory that the file modes would let the
unit's user write (the test makes it 1777): only the sandbox can refuse it. NON_LOOPBACK_HOST:PORT
listens (the test starts it): only the unit's IP allow list can refuse the connection.
"""

from __future__ import annotations

import errno
import os
import socket
import sys
from pathlib import Path
from typing import Callable


def attempt(what: str, action: Callable[[], None]) -> None:
    try:
        action()
    except OSError as exc:
        print(f"probe: {what}: refused ({errno.errorcode.get(exc.errno or 0, exc.errno)})", flush=True)
        return
    print(f"probe: {what}: allowed", flush=True)


def write(path: Path) -> Callable[[], None]:
    def action() -> None:
        path.write_text("probe\n")
        path.unlink()
    return action


def connect(host: str, port: int) -> Callable[[], None]:
    def action() -> None:
        with socket.create_connection((host, port), timeout=2.0):
            pass
    return action


def packet_socket() -> None:
    socket.socket(socket.AF_PACKET, socket.SOCK_RAW).close()


def main() -> int:
    elsewhere, target = Path(sys.argv[1]), sys.argv[2]
    host, port = target.rsplit(":", 1)
    print(f"probe: uid {os.getuid()} gid {os.getgid()}", flush=True)
    attempt("write /var/lib/ufmd", write(Path("/var/lib/ufmd/probe")))
    attempt(f"write {elsewhere}", write(elsewhere / "probe"))
    attempt(f"connect {target}", connect(host, int(port)))
    attempt("open an AF_PACKET socket", packet_socket)
    return 0


if __name__ == "__main__":
    sys.exit(main())
