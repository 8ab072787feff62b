"""Misuse of the `ufmd` command line, case by case: what each case prints first and its exit
status, none a traceback. tests/test_misuse.py asserts every case; run as a script, it prints
the table (markdown):

    .venv/bin/python tests/misuse.py

Each case runs `python -m ufmd ...` in a session of its own (a signal goes to its whole process
group, as Ctrl-C at a terminal does), next to one daemon on the simulated rig, RUNNING on a
free loopback port, and files made for the purpose (a recorded run, a Latin-1 configuration).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from daemon_process import free_port, running_daemon  # noqa: E402

CASE_TIMEOUT_S = 90.0
LOG_LINE = re.compile(r"(DEBUG|INFO|WARNING|ERROR|CRITICAL) [\w.]+: ")


@dataclass(frozen=True)
class Case:
    what: str  # the misuse, in words
    args: tuple[str, ...]  # ufmd's arguments: {dir} the cases' folder, {daemon} the daemon's endpoint,
    # {silent} that of a listener that never answers, {free} a free port
    exit_status: int  # what it must exit with
    says: str = ""  # a regular expression its output must match: the thing it names, or the fix
    signal: int = 0  # sent to the case's process group once `when` is seen
    when: str = ""  # a regular expression on its output; "connected": once it has connected to {silent}
    leaves_no: str = ""  # a path under {dir} that must not exist afterwards (no half-written output)


@dataclass(frozen=True)
class Outcome:
    case: Case
    exit_status: int
    output: str  # stdout and stderr, interleaved as they came
    signalled_at: int = 0  # how much of `output` had come when the signal was sent
    after_signal_s: float = 0.0  # from the signal to the exit

    @property
    def line(self) -> str:
        """What it says: its first line that is not a log record (the model's warning, the
        real-time report); for a case that sends a signal, the line it ends with."""
        lines = [line.strip() for line in self.output[self.signalled_at:].splitlines()
                 if line.strip() and not LOG_LINE.match(line)]
        return (lines[-1] if self.case.signal else lines[0]) if lines else ""

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.output


CASES = (
    Case("no command at all", (), 2, r"required: COMMAND"),
    Case("a misspelt command", ("stauts",), 2, r"did you mean 'status'"),
    Case("a misspelt option", ("status", "--conect", "tcp/127.0.0.1:7447"), 2, r"--conect"),
    Case("a timeout that is not a number", ("status", "--timeout", "abc"), 2, r"'abc': expected a number > 0"),
    Case("an endpoint without its protocol", ("status", "--connect", "127.0.0.1:7447"), 2, r"<protocol>/<address>"),
    Case("no daemon at the endpoint", ("status", "--connect", "tcp/127.0.0.1:{free}", "--timeout", "1"), 3,
         r"no daemon answers at .*--connect"),
    Case("a rig id the daemon does not serve", ("gains", "get", "--connect", "{daemon}", "--rig", "rig9",
                                                 "--timeout", "30"), 3, r"ufm/rig9/gains: no reply from .*another rig id\? --rig"),
    Case("gains set with one gain of three", ("gains", "set", "--kp", "5"), 2, r"missing ki, kd"),
    Case("gains set with a gain that is not finite", ("gains", "set", "--kp", "nan", "--ki", "1", "--kd", "1"), 2,
         r"kp = nan"),
    Case("gains set outside [gain_bounds]", ("gains", "set", "--kp", "50", "--ki", "4", "--kd", "0.4",
                                             "--connect", "{daemon}"), 1, r"kp = 50.0 outside the allowed \[2, 7\]"),
    Case("gains set --from a CSV recording", ("gains", "set", "--from", "{dir}/run.csv"), 2, r"run\.csv: not valid TOML"),
    Case("gains set --from a missing file", ("gains", "set", "--from", "{dir}/nothing.toml"), 2,
         r"nothing\.toml: cannot read"),
    Case("gains set --from a Latin-1 file", ("gains", "set", "--from", "{dir}/latin1.toml"), 2,
         r"latin1\.toml: line 1: byte 0xe9 is not UTF-8"),
    Case("arm while RUNNING", ("cmd", "arm", "--connect", "{daemon}"), 1,
         r"^refused: arm: not allowed in state RUNNING$"),
    Case("a command that does not exist", ("cmd", "fly"), 2, r"unknown 'fly'"),
    Case("a reference kind that does not exist", ("cmd", "reference", "--kind", "zigzag"), 2, r"did you mean|'zigzag'"),
    Case("a reference beyond the hub's limits", ("cmd", "reference", "--kind", "step", "--amplitude-rad", "5",
                                                  "--connect", "{daemon}"), 1, r"outside \[-1\.3, 1\.3\] rad"),
    Case("an experiment beyond the output limits", ("cmd", "experiment", "--kind", "prbs", "--amplitude-volts", "20",
                                                     "--connect", "{daemon}"), 1, r"outside the output limits \[-5, 5\] V"),
    Case("an open-loop experiment that would drift out", ("cmd", "experiment", "--kind", "prbs", "--amplitude-volts", "3",
                                                           "--connect", "{daemon}"), 1, r"model predicts the hub angle at"),
    Case("run an experiment that would drift out", ("run", "--sim", "--virtual-time", "--duration", "60", "--experiment",
                                                    "prbs", "--amplitude-volts", "1"), 2,
         r"refused at start-up: experiment prbs .*predicts the hub angle"),
    Case("run experiment options without an experiment", ("run", "--sim", "--virtual-time", "--duration", "1",
                                                          "--amplitude-volts", "1"), 2, r"without an experiment"),
    Case("check-config of a missing file", ("check-config", "{dir}/nothing.toml"), 2, r"nothing\.toml: cannot read"),
    Case("check-config of a Latin-1 file", ("check-config", "{dir}/latin1.toml"), 2, r"latin1\.toml: line 1: byte 0xe9"),
    Case("check-config of a wrong value", ("check-config", "{dir}/six.toml"), 2, r"\[gains\] kp = 'six': expected a number"),
    Case("check-config of a good file (prints ok)", ("check-config", "systemd/ufmd-sim.toml"), 0, r": ok \("),
    Case("check-config with an operator group this machine lacks", ("check-config", "{dir}/nogroup.toml"), 2,
         r"nogroup\.toml: \[bus\] operator_group = 'no-such-group-ufmd': no such group on this machine"),
    Case("run with an operator group this machine lacks (before the rig is touched)",
         ("run", "--sim", "--config", "{dir}/nogroup.toml", "--state-dir", "{dir}/nogroup"), 2,
         r"operator_group = 'no-such-group-ufmd': no such group on this machine", leaves_no="nogroup"),
    Case("run --virtual-time without --duration", ("run", "--sim", "--virtual-time"), 2, r"needs --duration"),
    Case("run with a negative duration", ("run", "--sim", "--duration", "-1"), 2, r"'-1': expected a number > 0"),
    Case("run --gains of a Latin-1 file", ("run", "--sim", "--virtual-time", "--duration", "1", "--gains",
                                           "{dir}/latin1.toml"), 2, r"latin1\.toml: line 1"),
    Case("run with a gain outside [gain_bounds]", ("run", "--sim", "--virtual-time", "--duration", "1", "--kp", "50"),
         2, r"--kp: kp = 50.0 outside"),
    Case("run on a port another daemon holds", ("run", "--sim", "--listen", "{daemon}", "--state-dir", "{dir}/taken"),
         2, r"already in use.*--listen"),
    Case("run with a state directory it cannot make", ("run", "--sim", "--state-dir", "/proc/ufmd/state"), 2,
         r"--state-dir \.ufmd/state"),
    Case("run with a missing configuration", ("run", "--config", "{dir}/nothing.toml"), 2, r"nothing\.toml: cannot read"),
    Case("a model that is neither preset nor file", ("model", "paper-fpa9"), 2, r"neither a preset"),
    Case("a model file in Latin-1", ("model", "{dir}/latin1.toml"), 2, r"latin1\.toml: line 1"),
    Case("identify a missing file", ("identify", "{dir}/nothing.csv"), 2, r"nothing\.csv"),
    Case("identify with orders written downwards", ("identify", "{dir}/run.csv", "--orders", "12-2"), 2,
         r"'12-2': the range runs downwards; write 2-12"),
    Case("identify a column that is not there", ("identify", "{dir}/run.csv", "--input", "volts", "--output",
                                                 "y_rad"), 2, r"volts"),
    Case("identify into a folder of other files", ("identify", "{dir}/run.csv", "--input", "u_volts", "--output",
                                                   "y_rad", "--orders", "2", "--methods", "ls", "--out", "{dir}/notes"),
         2, r"notes holds files ufmd did not write \(notes\.txt\)"),
    Case("tune a model that does not exist", ("tune", "--model", "paper-fpa9", "--out", "{dir}/tune-x"), 2,
         r"neither a preset"),
    Case("tune with a population of one", ("tune", "--population", "1", "--out", "{dir}/tune-y"), 2,
         r"population = 1"),
    Case("sim-device with a Latin-1 configuration", ("sim-device", "serial", "--config", "{dir}/latin1.toml"), 2,
         r"latin1\.toml: line 1"),
    Case("sim-device with a CAN node id out of range", ("sim-device", "can", "--node-id", "500"), 2,
         r"'500': expected a CAN node id 1\.\.127"),
    Case("Ctrl-C in identify", ("identify", "{dir}/run.csv", "--input", "u_volts", "--output", "y_rad", "--progress",
                                "--out", "{dir}/ident"), 130, r"interrupted \(Ctrl-C\): .*ident is as it was",
         signal.SIGINT, r"\[#*-+\] \d+/\d+", "ident"),
    Case("Ctrl-C in tune", ("tune", "--progress", "--generations", "5000", "--out", "{dir}/tune"), 130,
         r"interrupted \(Ctrl-C\): .*tune is as it was", signal.SIGINT, r"\[#*-+\] \d+/\d+", "tune"),
    Case("Ctrl-C in a virtual-time run with --record", ("run", "--sim", "--virtual-time", "--duration", "100000",
                                                        "--record", "{dir}/long.csv"), 130,
         r"SIGINT at t = .* interrupted, nothing recorded", signal.SIGINT, r"ufmd: gains", "long.csv"),
    Case("Ctrl-C while run starts its bus", ("run", "--sim", "--listen", "tcp/127.0.0.1:{free}", "--state-dir",
                                             "{dir}/s-int"), 130, r"SIGINT before the loop started; nothing was run",
         signal.SIGINT, r"heap of the main thread"),
    Case("SIGTERM while run starts its bus", ("run", "--sim", "--listen", "tcp/127.0.0.1:{free}", "--state-dir",
                                              "{dir}/s-term"), 143, r"SIGTERM before the loop started; nothing was run",
         signal.SIGTERM, r"heap of the main thread"),
    Case("Ctrl-C while connecting to something that is not a daemon", ("status", "--connect", "{silent}",
                                                                      "--timeout", "60"), 130,
         r"^ufmd: interrupted \(Ctrl-C\)$", signal.SIGINT, "connected"),
    Case("Ctrl-C in watch", ("watch", "--connect", "{daemon}"), 130, r"interrupted \(Ctrl-C\)", signal.SIGINT,
         r" lost, \d+/s"),
)


@dataclass(frozen=True)
class Fixtures:
    folder: Path  # the files the cases read and write
    daemon: str  # the endpoint of a daemon RUNNING on the simulated rig
    silent: str  # the endpoint of a listener that accepts connections and never answers
    connected: threading.Event  # set once something connected to it


@contextlib.contextmanager
def fixtures() -> Iterator[Fixtures]:
    """What the cases need, for as long as they run."""
    with tempfile.TemporaryDirectory(prefix="ufmd-misuse-") as tmp, socket.socket() as listener:
        folder = Path(tmp)
        (folder / "latin1.toml").write_bytes("# réglage\n[gains]\nkp = 6.0\n".encode("latin-1"))
        (folder / "six.toml").write_text("[gains]\nkp = 'six'\n")
        (folder / "nogroup.toml").write_text(f'[bus]\noperator_socket = "{folder}/operator.sock"\n'
                                             'operator_group = "no-such-group-ufmd"\n')
        (folder / "notes").mkdir()
        (folder / "notes" / "notes.txt").write_text("mine\n")
        recorded = subprocess.run([sys.executable, "-m", "ufmd", "run", "--sim", "--virtual-time", "--duration", "8",
                                   "--record", str(folder / "run.csv")], capture_output=True, text=True, cwd=REPO,
                                  timeout=CASE_TIMEOUT_S)
        assert recorded.returncode == 0, recorded.stderr
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        connected = threading.Event()
        threading.Thread(target=_accept, args=(listener, connected), daemon=True).start()
        with running_daemon(folder) as daemon:
            yield Fixtures(folder, daemon.endpoint, f"tcp/127.0.0.1:{listener.getsockname()[1]}", connected)


def _accept(listener: socket.socket, connected: threading.Event) -> None:
    """Take connections and say nothing, until the listener is closed."""
    peers = []
    with contextlib.suppress(OSError):
        while True:
            peers.append(listener.accept()[0])
            connected.set()


def run_case(case: Case, fx: Fixtures) -> Outcome:
    args = [a.format(dir=fx.folder, daemon=fx.daemon, silent=fx.silent, free=free_port()) for a in case.args]
    proc = subprocess.Popen([sys.executable, "-m", "ufmd", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    output: list[str] = []
    signalled_at, signalled_s = 0, time.monotonic()
    reader = threading.Thread(target=lambda: output.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        if case.signal:
            signalled_at = _signal_when(proc, case, output, fx)
            signalled_s = time.monotonic()
        proc.wait(CASE_TIMEOUT_S)
    except subprocess.TimeoutExpired:  # killed below: its outcome says so (status -9)
        pass
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        reader.join(10)
    return Outcome(case, proc.returncode, "".join(output), signalled_at, time.monotonic() - signalled_s)


def _signal_when(proc: subprocess.Popen, case: Case, output: list[str], fx: Fixtures) -> int:
    """Send the case's signal once its moment comes; how much output had come by then."""
    deadline = time.monotonic() + CASE_TIMEOUT_S
    while time.monotonic() < deadline and proc.poll() is None:
        seen = "".join(output)
        if {"connected": fx.connected.is_set}.get(case.when, lambda: bool(re.search(case.when, seen)))():
            os.killpg(proc.pid, case.signal)
            return len(seen)
        time.sleep(0.005)
    return 0


def run_all(fx: Fixtures, workers: int = 4) -> list[Outcome]:
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        return list(pool.map(lambda case: run_case(case, fx), CASES))


def table(outcomes: list[Outcome]) -> str:
    rows = ["| # | misuse | first line it prints (with a signal: the line it ends with) | exit status |",
            "|---|---|---|---|"]
    for number, o in enumerate(outcomes, 1):
        line = o.line.replace("|", "\\|")
        rows.append(f"| {number} | {o.case.what} | `{line}` | {o.exit_status}{' (traceback!)' if o.traceback else ''} |")
    return "\n".join(rows)


def main() -> None:
    started = time.monotonic()
    with fixtures() as fx:
        outcomes = run_all(fx)
        print(table(outcomes).replace(str(fx.folder), "$DIR"))
    tracebacks = sum(o.traceback for o in outcomes)
    print(f"\n{len(outcomes)} cases in {time.monotonic() - started:.1f} s, {tracebacks} traceback(s); "
          f"python {sys.version.split()[0]}")


if __name__ == "__main__":
    main()
