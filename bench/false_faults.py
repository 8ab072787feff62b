"""False-fault campaign: does the daemon cry wolf on an ordinary, busy PC? (prints numbers)

    .venv/bin/python bench/false_faults.py --campaign serial [--runs 10] [--minutes 10]
    .venv/bin/python bench/false_faults.py --campaign sim    [--runs 10] [--minutes 10]
    .venv/bin/python bench/false_faults.py --true-faults

Each run is the real `ufmd run` (its bus on a loopback port, its real-time set-up) with the arm
kept moving by a sine reference, `--burners` CPU-burning processes beside it, and `--pauses`
SIGSTOP/SIGCONT pauses of 20-80 ms of the daemon's control process at random moments (seeded),
as a busy host would inflict. `serial`: 100 Hz over the emulated serial board
(`ufmd sim-device serial`, wall clock) in another process, at SCHED_FIFO 5 below the daemon's
control thread (`--fifo-priority`, default 80), as a hardware board answers whatever the host
runs (without it, the burners starve the board itself: 5 of its replies in a row came later than
7.5 ms once in the first seconds of a run); `sim`: 1 kHz on the simulated rig.
A row per run: faults (the target is none), what was counted instead (late wakes, missed
periods, cycles without a sample and how many of those the board answered late, overruns), and
each CPU's steal time over the run (the time the hypervisor did not run this virtual machine's
CPU although it had work: a stalled virtual CPU
stops whatever runs on it, the emulated board included, as no hardware board would be). A run
that faults keeps its configuration and logs in a folder it names.

`serial` puts the board and the daemon's control thread on the same CPU (the last one; `[rt] cpus`
and taskset), unless `--float-board`: a hardware board is never stopped by what stops the host, and
on one CPU a virtual CPU taken away stops both, so the daemon sees its own late wake (counted), not
a board that fell silent while it ran on the other CPU.

`--true-faults` checks that real faults still latch, in the same conditions (burners, 1 kHz sim or
100 Hz serial): an encoder jump and a stuck encoder on the rig, and the serial board vanishing
(SIGKILL), each with the cycles it took.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[1]
UFMD = [sys.executable, "-m", "ufmd"]
SINE = '[reference]\nkind = "sine"\namplitude_rad = 0.3\nfrequency_hz = 0.2\n'
SUMMARY = re.compile(
    r"loop: (?P<cycles>\d+) cycles, (?P<overruns>\d+) overruns, (?P<missed>\d+) missed periods, "
    r"(?P<late>\d+) late wakes, (?P<misses>\d+) cycles without a sample \((?P<answered_late>\d+) answered late\), (?P<faults>\d+) faults; .*"
    r"wake p50 (?P<wake50>[\d.]+) us, p99 (?P<wake99>[\d.]+) us, max (?P<wakemax>[\d.]+) us"
)
FAULT_LINE = re.compile(r"cycle (\d+): fault: (.*)")
#: The board runs this much below the daemon's control thread (SCHED_FIFO 80 by default).
BOARD_BELOW_DAEMON = 5


def steal_ms() -> list[float]:
    """Time each CPU of this virtual machine was runnable but not run by the hypervisor, so far."""
    ticks = os.sysconf("SC_CLK_TCK")
    with open("/proc/stat") as f:
        rows = [line.split() for line in f if line.startswith("cpu") and line[3].isdigit()]
    return [int(row[8]) * 1000 / ticks for row in rows]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def burners(count: int) -> Iterator[None]:
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


@contextlib.contextmanager
def serial_board(tmp: Path, device_toml: str = "", cpu: int | None = None,
                 daemon_priority: int = 80) -> Iterator[tuple[subprocess.Popen, Path]]:
    """The emulated board in a process of its own; on `cpu` alone when given (the daemon's)."""
    link = tmp / "board"
    # SCHED_FIFO just below the daemon: the emulated board answers as hardware would, whatever the burners do.
    priority = daemon_priority - BOARD_BELOW_DAEMON
    command = [*UFMD, "sim-device", "serial", "--link", str(link), "--fifo-priority", str(priority)]
    if cpu is not None:
        command = ["taskset", "--cpu-list", str(cpu), *command]
    if device_toml:
        (tmp / "device.toml").write_text(device_toml)
        command += ["--config", str(tmp / "device.toml")]
    board = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO)
    try:
        deadline = time.monotonic() + 30
        while not link.exists():
            if time.monotonic() > deadline or board.poll() is not None:
                raise RuntimeError("the emulated board did not come up")
            time.sleep(0.05)
        yield board, link
    finally:
        if board.poll() is None:
            board.terminate()
            board.wait(10)


def daemon_toml(campaign: str, tmp: Path, port: Path | None, extra: str = "", name: str = "state") -> str:
    """A run of its own state directory: after a fault, a run on the same one would come up IDLE."""
    head = f'[daemon]\nautostart = true\nstate_dir = "{tmp / name}"\n[bus]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
    if campaign == "serial":
        return head + f'[hal]\nbackend = "serial"\n[serial]\nport = "{port}"\n' + SINE + extra
    return head + "[loop]\nperiod_s = 0.001\n" + SINE + extra


@dataclass
class Run:
    returncode: int
    out: str
    err: str

    def summary(self) -> dict[str, float]:
        match = SUMMARY.search(self.out)
        if not match:
            raise RuntimeError(f"no summary in the output:\n{self.out[-2000:]}\n{self.err[-2000:]}")
        return {k: float(v) for k, v in match.groupdict().items()}

    def faults(self) -> list[tuple[int, str]]:
        return [(int(c), text) for c, text in FAULT_LINE.findall(self.err)]


def run_daemon(config: Path, duration_s: float, pauses: int, seed: int, record: Path | None = None,
               during=None) -> Run:
    """`ufmd run` for `duration_s`, paused `pauses` times; `during(pid, t0)` runs alongside."""
    command = [*UFMD, "run", "--config", str(config), "--duration", str(duration_s)]
    if record is not None:
        command += ["--record", str(record)]
    out_path, err_path = config.with_suffix(".out"), config.with_suffix(".err")
    with open(out_path, "w") as out, open(err_path, "w") as err:
        daemon = subprocess.Popen(command, stdout=out, stderr=err, cwd=REPO)
        started = time.monotonic()
        try:
            rng = random.Random(seed)
            moments = sorted(rng.uniform(5.0, max(6.0, duration_s - 5.0)) for _ in range(pauses))
            for moment in moments:
                time.sleep(max(0.0, started + moment - time.monotonic()))
                if daemon.poll() is not None:
                    break
                length_s = rng.uniform(0.020, 0.080)
                os.kill(daemon.pid, signal.SIGSTOP)
                time.sleep(length_s)
                os.kill(daemon.pid, signal.SIGCONT)
            if during is not None:
                during(daemon.pid, started)
            daemon.wait(duration_s + 120)
        finally:
            if daemon.poll() is None:
                daemon.kill()
                daemon.wait()
    return Run(daemon.returncode, out_path.read_text(), err_path.read_text())


def campaign(name: str, runs: int, minutes: float, pauses: int, burner_count: int, seed: int, rt_toml: str = "",
             board_cpu: int | None = None, daemon_priority: int = 80) -> None:
    rate = "100 Hz, emulated serial board in another process" if name == "serial" else "1 kHz, simulated rig"
    print(f"campaign {name}: {runs} runs x {minutes:g} min at {rate}; {burner_count} CPU burners, "
          f"{pauses} pauses of 20-80 ms each; kernel {os.uname().release}, {os.cpu_count()} cpus"
          + (f"; {' '.join(rt_toml.split())}" if rt_toml else "")
          + (f"; the board on CPU {board_cpu} too" if board_cpu is not None else ""), flush=True)
    print("run | faults | cycles | late wakes | missed periods | cycles without a sample (answered late) | overruns | wake p99 / max (us) "
          "| steal per CPU (ms) | fault reasons")
    totals = {"faults": 0, "late": 0, "missed": 0, "misses": 0, "answered_late": 0, "overruns": 0}
    for k in range(runs):
        with tempfile.TemporaryDirectory(prefix="ufmd-false-faults-") as t, burners(burner_count):
            tmp = Path(t)
            with (serial_board(tmp, cpu=board_cpu, daemon_priority=daemon_priority) if name == "serial" else contextlib.nullcontext((None, None))) as (_, port):
                config = tmp / "ufmd.toml"
                config.write_text(daemon_toml(name, tmp, port, rt_toml))
                steal_before = steal_ms()
                result = run_daemon(config, minutes * 60, pauses, seed + k)
                steal = "/".join(f"{after - before:.0f}" for before, after in zip(steal_before, steal_ms()))
            if result.faults():
                kept = Path(tempfile.mkdtemp(prefix=f"ufmd-false-faults-run{k + 1}-"))
                for log in tmp.glob("*.*"):
                    if log.is_file():
                        shutil.copy(log, kept)
                print(f"(run {k + 1} faulted: its configuration and logs are kept in {kept})", flush=True)
        s = result.summary()
        reasons = "; ".join(text for _, text in result.faults()) or "-"
        for key in totals:
            totals[key] += int(s[key])
        print(f"{k + 1} | {int(s['faults'])} | {int(s['cycles'])} | {int(s['late'])} | {int(s['missed'])} | "
              f"{int(s['misses'])} ({int(s['answered_late'])}) | {int(s['overruns'])} | {s['wake99']:.0f} / {s['wakemax']:.0f} | {steal} | {reasons}",
              flush=True)
    print(f"total | {totals['faults']} faults | late wakes {totals['late']}, missed periods {totals['missed']}, "
          f"cycles without a sample {totals['misses']} ({totals['answered_late']} answered late), overruns {totals['overruns']}", flush=True)


def true_faults(burner_count: int) -> None:
    print(f"true faults, each with {burner_count} CPU burners beside it:", flush=True)
    with tempfile.TemporaryDirectory(prefix="ufmd-true-faults-") as t, burners(burner_count):
        tmp = Path(t)
        # An encoder that jumps: in the cycle of the first sample after the jump.
        jump = '[[sim.faults]]\nkind = "encoder-jump"\nat_s = 10.0\nrad = 0.5\n'
        (tmp / "jump.toml").write_text(daemon_toml("sim", tmp, None, jump, "jump"))
        result = run_daemon(tmp / "jump.toml", 12.0, 0, 0)
        (cycle, reason), = result.faults()[:1] or [(None, "no fault")]
        print(f"  encoder jump of 0.5 rad at t = 10 s, 1 kHz: fault at cycle {cycle} (the jump's cycle is 10000): {reason}")
        # A stuck encoder: stuck_s after the output reaches stuck_min_volts.
        stuck = '[[sim.faults]]\nkind = "encoder-stuck"\nat_s = 10.0\n'
        (tmp / "stuck.toml").write_text(daemon_toml("sim", tmp, None, stuck, "stuck"))
        record = tmp / "stuck.csv"
        result = run_daemon(tmp / "stuck.toml", 14.0, 0, 0, record)
        (cycle, reason), = result.faults()[:1] or [(None, "no fault")]
        print(f"  stuck encoder from t = 10 s, 1 kHz: fault at cycle {cycle}, "
              f"{_cycles_since_driving_hard(record, 10.0, 1.0, cycle)} cycles after the output reached 1 V: {reason}")
        # The serial board vanishing: how many cycles after its last sample.
        with serial_board(tmp) as (board, port):
            (tmp / "gone.toml").write_text(daemon_toml("serial", tmp, port, name="gone"))
            record = tmp / "gone.csv"

            def kill_the_board(pid: int, started: float) -> None:
                time.sleep(max(0.0, started + 8.0 - time.monotonic()))
                board.kill()

            result = run_daemon(tmp / "gone.toml", 12.0, 0, 0, record, during=kill_the_board)
        (cycle, reason), = result.faults()[:1] or [(None, "no fault")]
        print(f"  serial board killed (SIGKILL) 8 s in, 100 Hz: fault at cycle {cycle}, "
              f"{_cycles_since_last_sample(record, cycle)} cycle(s) after its last sample: {reason}")
        # A stuck encoder on the serial board.
        with serial_board(tmp, '[device]\n[[device.rig.faults]]\nkind = "encoder-stuck"\nat_s = 12.0\n') as (_, port):
            (tmp / "sstuck.toml").write_text(daemon_toml("serial", tmp, port, name="sstuck"))
            record = tmp / "sstuck.csv"
            result = run_daemon(tmp / "sstuck.toml", 20.0, 0, 0, record)
        (cycle, reason), = result.faults()[:1] or [(None, "no fault")]
        print(f"  stuck encoder on the serial board, 100 Hz: fault at cycle {cycle}: {reason}")


def _rows(record: Path) -> list[dict[str, float]]:
    with open(record) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _cycles_since_driving_hard(record: Path, from_s: float, volts: float, fault_cycle: int | None) -> str:
    if fault_cycle is None:
        return "?"
    rows = _rows(record)
    period = rows[1]["t_s"] - rows[0]["t_s"]
    hard = next((round(r["t_s"] / period) for r in rows if r["t_s"] >= from_s and abs(r["u_volts"]) >= volts), None)
    return "?" if hard is None else str(fault_cycle - hard)


def _cycles_since_last_sample(record: Path, fault_cycle: int | None) -> str:
    if fault_cycle is None:
        return "?"
    rows = _rows(record)
    period = rows[1]["t_s"] - rows[0]["t_s"]
    good = [round(r["t_s"] / period) for r in rows if r["y_rad"] == r["y_rad"] and round(r["t_s"] / period) < fault_cycle]
    return "?" if not good else str(fault_cycle - good[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--campaign", choices=("serial", "sim"))
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--pauses", type=int, default=20)
    parser.add_argument("--burners", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--true-faults", action="store_true")
    parser.add_argument("--fifo-priority", type=int, default=80, metavar="P",
                        help="the daemon's [rt] fifo_priority, the board P - 5 (default 80; above other real-time work on the machine, e.g. 90)")
    parser.add_argument("--float-board", action="store_true",
                        help="serial: let the board and the control thread run on any CPU (default: both on the last one)")
    parser.add_argument("--companion-priority", type=int, metavar="P",
                        help="the daemon's [rt] companion_priority (default: its own default; 0 leaves its other threads at normal priority)")
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a stopped campaign still ends its burners and boards
    if args.campaign:
        rt_keys = [f"fifo_priority = {args.fifo_priority}"]
        if args.companion_priority is not None:
            rt_keys.append(f"companion_priority = {args.companion_priority}")
        board_cpu = None if args.campaign != "serial" or args.float_board else max(os.sched_getaffinity(0))
        if board_cpu is not None:
            rt_keys.append(f"cpus = [{board_cpu}]")
        rt_toml = "[rt]\n" + "\n".join(rt_keys) + "\n"
        campaign(args.campaign, args.runs, args.minutes, args.pauses, args.burners, args.seed, rt_toml, board_cpu,
                 args.fifo_priority)
    if args.true_faults:
        true_faults(args.burners)
    if not (args.campaign or args.true_faults):
        parser.error("give --campaign serial|sim and/or --true-faults")


if __name__ == "__main__":
    main()
