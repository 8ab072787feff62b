"""systemd's notification protocol (sd_notify), without a dependency: one datagram of
`KEY=value` lines to the socket named by $NOTIFY_SOCKET ('@' starts an abstract name).

`Notifier` sends READY=1, STATUS=, STOPPING=1; it does nothing when the daemon does not run
under a Type=notify unit. `Heartbeat` is a thread that sends WATCHDOG=1 every half watchdog
interval, but only when the loop's cycle counter has advanced since its last tick: a process
whose loop is stalled stays silent, and systemd restarts it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
from typing import Callable, Mapping

log = logging.getLogger("ufmd.notify")


def socket_address(name: str) -> str | bytes:
    """The address of $NOTIFY_SOCKET: a path, or an abstract name ('@' becomes NUL)."""
    return b"\0" + name[1:].encode() if name.startswith("@") else name


def watchdog_interval_s(environ: Mapping[str, str], pid: int) -> float | None:
    """Half of $WATCHDOG_USEC (sd_watchdog_enabled's rule), or None when no watchdog is
    asked of this process."""
    usec = environ.get("WATCHDOG_USEC", "")
    owner = environ.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) == 0 or (owner and owner != str(pid)):
        return None
    return int(usec) / 2e6


#: How long READY=1 and STOPPING=1, said only once, may wait for a reader that has fallen behind.
MUST_ARRIVE_WAIT_S = 1.0


class Notifier:
    def __init__(self, address: str | bytes | None) -> None:
        self.address = address
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) if address else None
        self._warned = False
        self._lock = threading.Lock()

    @classmethod
    def from_environ(cls, environ: Mapping[str, str] = os.environ) -> Notifier:
        name = environ.get("NOTIFY_SOCKET", "")
        return cls(socket_address(name) if name else None)

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def send(self, *assignments: str, must_arrive: bool = False) -> None:
        """One datagram; a failure is logged once and never stops the daemon. It never waits for
        a reader that has fallen behind (the datagram is dropped: the next one says the same),
        unless it `must_arrive` (READY=1, STOPPING=1, said once): then up to MUST_ARRIVE_WAIT_S."""
        if self._socket is None:
            return
        try:
            with self._lock:  # the heartbeat's thread sends too
                self._socket.settimeout(MUST_ARRIVE_WAIT_S if must_arrive else 0.0)
                self._socket.sendto("\n".join(assignments).encode(), self.address)
        except OSError as exc:
            if not self._warned:
                log.warning("sd_notify to %r failed: %s", self.address, exc)
                self._warned = True

    def ready(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}", must_arrive=True)

    def stopping(self) -> None:
        self.send("STOPPING=1", "STATUS=stopping, output safe", must_arrive=True)

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


class Heartbeat:
    """Every `interval_s`: STATUS=, with WATCHDOG=1 when `progress()` has moved since the last
    tick. A context manager: the thread runs inside the `with` block."""

    def __init__(
        self,
        notifier: Notifier,
        progress: Callable[[], int],
        status: Callable[[], str],
        interval_s: float,
        watchdog: bool,
    ) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s = {interval_s!r}: expected > 0")
        self.notifier = notifier
        self.progress = progress
        self.status = status
        self.interval_s = interval_s
        self.watchdog = watchdog
        self._stop = threading.Event()
        self._scheduling = (os.SCHED_OTHER, os.sched_param(0))
        self._thread = threading.Thread(target=self._run, name="ufmd-heartbeat", daemon=True)

    def __enter__(self) -> Heartbeat:
        if self.notifier.enabled:
            self._scheduling = (os.sched_getscheduler(0), os.sched_getparam(0))
            self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def _run(self) -> None:
        # The creator's scheduling (a real-time daemon's companion priority, ufmd.rt), which a
        # thread started by a SCHED_RESET_ON_FORK thread loses: this one takes the GIL each tick.
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, *self._scheduling)
        last = self.progress()
        while not self._stop.wait(self.interval_s):
            now = self.progress()
            if now != last:
                fields = ("WATCHDOG=1",) if self.watchdog else ()
                self.notifier.send(*fields, f"STATUS={self.status()}")
            else:
                self.notifier.send(f"STATUS=loop stalled at cycle {now}; {self.status()}")
            last = now
