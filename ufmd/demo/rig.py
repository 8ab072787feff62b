"""The daemon on the simulated rig, started as an operator starts it (`ufmd run --sim`, a process
of its own, on a free loopback port) and driven only through its Zenoh interface.

The daemon runs in its own process group, so that Ctrl-C reaches the demo alone, and the demo
ends it whatever happens: `cmd stop`, then SIGTERM, then SIGKILL, each with a deadline.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

from ufmd.bus_config import free_loopback_endpoint
from ufmd.client import Client, ClientError
from ufmd.interrupts import interrupts_held
from ufmd.pid import PidGains

#: How long the daemon may take to answer its first status query.
START_DEADLINE_S = 30.0
#: How long `cmd stop`, then SIGTERM, may take to end it.
STOP_DEADLINE_S = 10.0
REQUESTER = "ufmd demo"


class DemoError(RuntimeError):
    """A step of the demo failed; the text says which and why (the daemon's log is kept)."""


@contextlib.contextmanager
def running_rig(folder: Path) -> Iterator[DemoRig]:
    """The daemon started, and ended however the block ends (an interrupt included)."""
    rig = DemoRig(folder)
    try:
        rig.start()
        yield rig
    finally:
        rig.end()


class DemoRig:
    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.state_dir = folder / "state"
        self.log_path = folder / "daemon.log"
        self.endpoint = free_loopback_endpoint()
        self.process: subprocess.Popen[bytes] | None = None
        self._client: Client | None = None

    def start(self) -> None:
        with interrupts_held(), open(self.log_path, "w") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "ufmd", "run", "--sim", "--listen", self.endpoint,
                 "--state-dir", str(self.state_dir)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, process_group=0,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )

    # -- up and down ---------------------------------------------------------------------------

    def wait_up(self) -> dict[str, Any]:
        """The first status of a daemon whose loop is reading the rig (it comes up IDLE): until
        its first sample the hub angle is unknown and an experiment is refused."""
        end = time.monotonic() + START_DEADLINE_S
        last = "no answer yet"
        while time.monotonic() < end:
            self._alive()
            try:
                self._client = self._client or Client(connect=(self.endpoint,), timeout_s=5.0)
                status = self._client.status()
                if status["cycle"] > 0:
                    return status
                last = f"state {status['state']}, no cycle yet"
            except ClientError as exc:
                last = str(exc)
            time.sleep(0.05)
        raise DemoError(f"the daemon did not answer within {START_DEADLINE_S:g} s ({last}); its log: {self.log_path}")

    def stop(self) -> int:
        """`cmd stop`, and the daemon's exit status."""
        process = self._alive()
        self.command("stop")
        try:
            return process.wait(STOP_DEADLINE_S)
        except subprocess.TimeoutExpired:
            raise DemoError(f"the daemon did not end within {STOP_DEADLINE_S:g} s of cmd stop; its log: "
                            f"{self.log_path}") from None

    def end(self) -> None:
        """However the demo ends: the session closed, the daemon ended (SIGTERM, then SIGKILL)."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(STOP_DEADLINE_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    # -- requests --------------------------------------------------------------------------------

    def command(self, name: str, **arguments: Any) -> dict[str, Any]:
        """An accepted command's reply; a refused one is a DemoError with the daemon's reason."""
        answer = self._ask(lambda c: c.command(name, arguments, REQUESTER))
        if not answer.get("ok"):
            raise DemoError(f"cmd {name}: refused: {answer.get('reason') or answer.get('detail')}")
        return answer

    def set_gains(self, gains: PidGains) -> dict[str, Any]:
        answer = self._ask(lambda c: c.set_gains(gains, REQUESTER))
        if not answer.get("ok"):
            raise DemoError(f"gains {gains}: refused: {answer.get('reason')}")
        return answer

    def status(self) -> dict[str, Any]:
        return self._ask(lambda c: c.status())

    def wait_for(self, done: Callable[[dict[str, Any]], bool], deadline_s: float, what: str) -> dict[str, Any]:
        """The first status for which `done` holds; a fault on the way is a DemoError."""
        end = time.monotonic() + deadline_s
        while True:
            status = self.status()
            if status["state"] == "FAULT":
                raise DemoError(f"the rig faulted while waiting for {what}: {status['fault']}; its log: {self.log_path}")
            if done(status):
                return status
            if time.monotonic() > end:
                raise DemoError(f"no {what} within {deadline_s:g} s (state {status['state']}); its log: {self.log_path}")
            time.sleep(0.05)

    def _ask(self, request: Callable[[Client], dict[str, Any]]) -> dict[str, Any]:
        self._alive()
        if self._client is None:
            raise DemoError("the daemon is not up yet")
        try:
            return request(self._client)
        except ClientError as exc:
            raise DemoError(f"{exc}; the daemon's log: {self.log_path}") from None

    def _alive(self) -> subprocess.Popen[bytes]:
        if self.process is None:
            raise DemoError("the daemon was not started")
        code = self.process.poll()
        if code is not None:
            raise DemoError(f"the daemon ended (status {code}); its log: {self.log_path}")
        return self.process
