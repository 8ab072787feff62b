"""Start `ufmd run` as a subprocess on a free loopback port, and always reap it."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

from ufmd.client import Client, ClientError

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UfmdProcess:
    """`python -m ufmd ARGS`, its output in `log_path` (with `pipe_stdout`, stderr only: stdout is
    the caller's to read); `stop` always reaps it."""

    def __init__(self, args: list[str], log_path: Path, pipe_stdout: bool = False,
                 preexec_fn: Callable[[], None] | None = None) -> None:
        self.log_path = log_path
        self._log = open(log_path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ufmd", *args],
            stdout=subprocess.PIPE if pipe_stdout else self._log,
            stderr=self._log if pipe_stdout else subprocess.STDOUT, cwd=REPO, text=pipe_stdout,
            env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=preexec_fn,
        )

    def stop(self, timeout_s: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._log.close()
        return self.proc.returncode

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()


class DaemonProcess(UfmdProcess):
    def __init__(self, args: list[str], endpoint: str, log_path: Path, preexec_fn: Callable[[], None] | None = None) -> None:
        super().__init__(["run", *args], log_path, preexec_fn=preexec_fn)
        self.endpoint = endpoint

    def client(self, timeout_s: float = 3.0) -> Client:
        return Client(connect=(self.endpoint,), timeout_s=timeout_s)

    def wait_ready(self, deadline_s: float = 30.0, state: str = "RUNNING") -> None:
        end = time.monotonic() + deadline_s
        last = "no answer yet"
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}:\n{self.output()}")
            try:
                with self.client(timeout_s=1.0) as c:
                    seen = c.status()["state"]
                    if seen == state:
                        return
                    last = f"state {seen}"
            except ClientError as exc:
                last = str(exc)
            time.sleep(0.1)
        raise AssertionError(f"daemon not in state {state} within {deadline_s} s (last: {last}):\n{self.output()}")

@contextlib.contextmanager
def running_daemon(
    tmp_path: Path, *extra: str, state_dir: Path | None = None, endpoint: str | None = None, state: str = "RUNNING",
    preexec_fn: Callable[[], None] | None = None,
) -> Iterator[DaemonProcess]:
    """The daemon on the simulated rig, started with --autostart, once it reports `state`; with
    `endpoint`, the caller's configuration (in `extra`) opens it, else it listens on a free
    loopback port; `preexec_fn` runs in the child before the exec."""
    directory = state_dir or (tmp_path / "state")
    listen = [] if endpoint else ["--listen", endpoint := f"tcp/127.0.0.1:{free_port()}"]
    daemon = DaemonProcess(
        ["--sim", "--autostart", *listen, "--state-dir", str(directory), *extra],
        endpoint, tmp_path / f"daemon-{time.monotonic_ns()}.log", preexec_fn,
    )
    try:
        daemon.wait_ready(state=state)
        yield daemon
    finally:
        daemon.stop()


def wait_for(predicate, deadline_s: float, what: str):
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"{what}: not within {deadline_s} s")
