"""What starting the daemon and its clients costs (prints numbers; not a test).

    .venv/bin/python bench/startup.py [--repeat 7]

- import time: the modules `ufmd run --sim` imports before its first cycle, and those of
  `ufmd status`, each in a fresh interpreter (median of --repeat runs; the interpreter's own
  start-up is printed apart);
- whole commands from the shell, in one run against `python3 -c pass` (the interpreter alone,
  the floor): `ufmd --help`, `ufmd status` and `ufmd gains get` against a running daemon, and
  one tab completion (`ufmd gains set --k<TAB>`), interleaved round by round so that a busy
  machine slows each alike (median of --repeat rounds);
- exec → READY=1: from starting `ufmd run --sim` to its sd_notify READY (a socket of ours);
- resident memory of the running daemon with the default real-time set-up (memory locked):
  its control process and its bus process, for `--duration 10` and `--duration 86400`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
UFMD = [sys.executable, "-m", "ufmd"]
#: The command as an operator types it: the venv's console script, where it is installed.
SCRIPT = Path(sys.executable).with_name("ufmd")

RUN_IMPORTS = "from ufmd.parser import _parser; _parser('run'); import ufmd.daemon, hal_sim.simhal"
STATUS_IMPORTS = "from ufmd.parser import _parser; _parser('status'); import ufmd.client"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def seconds_to_import(code: str, repeat: int) -> float:
    script = f"import time; t = time.perf_counter(); {code}; print(time.perf_counter() - t)"
    runs = [float(subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                                 cwd=REPO).stdout) for _ in range(repeat)]
    return statistics.median(runs)


def seconds_to_run(command: list[str], repeat: int) -> float:
    runs = []
    for _ in range(repeat):
        started = time.perf_counter()
        subprocess.run(command, capture_output=True, check=False, cwd=REPO)
        runs.append(time.perf_counter() - started)
    return statistics.median(runs)


def whole_commands(endpoint: str, repeat: int) -> dict[str, float]:
    """Median wall time of each command, the commands taking turns within each round."""
    ufmd = [str(SCRIPT)] if SCRIPT.exists() else UFMD
    line = "ufmd gains set --k"
    completion = {**os.environ, "_ARGCOMPLETE": "1", "COMP_LINE": line, "COMP_POINT": str(len(line)),
                  "_ARGCOMPLETE_STDOUT_FILENAME": os.devnull}
    commands = {
        "python3 -c pass (the floor)": ([sys.executable, "-c", "pass"], None),
        "ufmd --help": ([*ufmd, "--help"], None),
        "ufmd status": ([*ufmd, "status", "--connect", endpoint], None),
        "ufmd gains get": ([*ufmd, "gains", "get", "--connect", endpoint], None),
        "tab completion of `ufmd gains set --k`": (ufmd, completion),
    }
    runs: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(repeat):
        for name, (command, env) in commands.items():
            started = time.perf_counter()
            result = subprocess.run(command, capture_output=True, check=False, cwd=REPO, env=env)
            runs[name].append(time.perf_counter() - started)
            if result.returncode != 0:
                raise SystemExit(f"{name}: exit status {result.returncode}: {result.stderr.decode()[-300:]}")
    return {name: statistics.median(values) for name, values in runs.items()}


def start_daemon(state: Path, duration_s: float, notify: str) -> tuple[subprocess.Popen, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "NOTIFY_SOCKET": notify}
    proc = subprocess.Popen(
        [*UFMD, "run", "--sim", "--autostart", "--duration", str(duration_s), "--listen", endpoint,
         "--state-dir", str(state)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO, env=env,
    )
    return proc, endpoint


class Notifications:
    """Reads the daemons' sd_notify datagrams as systemd does, all the time: a notify socket
    nobody reads fills (net.unix.max_dgram_qlen datagrams) and then blocks the daemon's sender."""

    def __init__(self, sock: socket.socket) -> None:
        self.received: queue.Queue[bytes] = queue.Queue()
        threading.Thread(target=self._read, args=(sock,), daemon=True).start()

    def _read(self, sock: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while True:
                self.received.put(sock.recv(4096))

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while b"READY=1" not in self.received.get(timeout=max(0.0, deadline - time.monotonic())):
            pass


def kib(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    n = args.repeat
    print(f"kernel {os.uname().release}, {os.cpu_count()} cpus, python {sys.version.split()[0]}; medians of {n} runs")
    bare = seconds_to_run([sys.executable, "-c", "pass"], n)
    print(f"interpreter start-up alone: {bare:.3f} s")
    print(f"import time, ufmd run --sim:  {seconds_to_import(RUN_IMPORTS, n):.3f} s")
    print(f"import time, ufmd status:     {seconds_to_import(STATUS_IMPORTS, n):.3f} s")
    with tempfile.TemporaryDirectory() as tmp, socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        notify = str(Path(tmp) / "notify")
        sock.bind(notify)
        notifications = Notifications(sock)
        ready = []
        for i in range(n):
            started = time.perf_counter()
            proc, endpoint = start_daemon(Path(tmp) / f"state{i}", 60.0, notify)
            try:
                notifications.wait_ready()
                ready.append(time.perf_counter() - started)
                if i == 0:
                    times = whole_commands(endpoint, n)
                    floor = times["python3 -c pass (the floor)"]
                    print("| whole command (against the running daemon) | wall time | above the floor |")
                    print("|---|---|---|")
                    for name, seconds in times.items():
                        print(f"| {name} | {seconds:.3f} s | {seconds - floor:+.3f} s |")
            finally:
                proc.terminate()
                proc.wait(60)
        print(f"exec -> READY=1, ufmd run --sim: {statistics.median(ready):.3f} s (range {min(ready):.3f}-{max(ready):.3f})")
        for duration in (10.0, 86400.0):
            proc, _ = start_daemon(Path(tmp) / f"mem{duration:g}", duration, notify)
            try:
                notifications.wait_ready()
                time.sleep(3.0)
                children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
                bus = int(children[0])
                control_rss, bus_rss = kib(proc.pid, "VmRSS") / 1024, kib(bus, "VmRSS") / 1024
                print(f"--duration {duration:g}: resident control process {control_rss:.1f} MiB "
                      f"(locked range {kib(proc.pid, 'VmLck') / 1024:.0f} MiB, MCL_ONFAULT), bus process {bus_rss:.1f} MiB, "
                      f"together {control_rss + bus_rss:.1f} MiB")
            finally:
                proc.terminate()
                proc.wait(60)


if __name__ == "__main__":
    main()
