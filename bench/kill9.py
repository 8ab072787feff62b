"""kill -9 campaign: does "accepted" mean kept? (prints numbers)

    nice -n 19 .venv/bin/python bench/kill9.py [--kills 1000] [--seed 1] [--window 4] [--json]

Each round starts the real `ufmd run --sim` (real time, its bus on a loopback port, one state
directory for the whole campaign), and a client of Zenoh and msgpack only pushes gain sets to it,
`--window` at a time, each of them new (Kp grows by 1e-5 a request) and named in its `requester`.
At a random moment (seeded: uniform over the first `--push-s` of pushing, or, one round in
`--startup-every`, uniform over the first second after exec, while it starts) the control process
is killed with SIGKILL; its bus process, left alone, finishes and exits by itself (the campaign
waits for it). A reply that came before the bus process was gone is an answer; a request without
one is unanswered. Then the state directory is checked, the daemon started again, and checked:

- corrupt: gains.json that is not a whole record of ufmd's, or a line of audit.jsonl that is not
  JSON, other than a torn last line; a torn last line (a write the kill cut short) is counted
  apart, and as corrupt if the next start does not cut it off and say so;
- acknowledged changes lost: the gains the restarted daemon runs (and gains.json) are not the last
  set acknowledged, nor one sent after it, or an acknowledged request has no "accepted" record in
  the audit log;
- values never acknowledged: the gains the restarted daemon runs are neither the last acknowledged
  set (before the first acknowledgement: the configured gains; in a round with none: those the
  last check found) nor a set sent after it whose reply never came (a refused set counts here).

The daemon runs without real-time set-up ([rt] off: the campaign may run beside other work) and
without gain predictions (they touch no file, and would slow each reply). A first problem keeps
the daemon's logs (the folder is printed); the exit status is 1 when anything was counted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from ufmd.bus_config import free_loopback_endpoint
from ufmd.zenoh_session import session_config

REPO = Path(__file__).resolve().parents[1]
CONFIGURED = (6.0, 4.4613, 0.5)  # the built-in gains: what a state directory without gains.json runs
KI, KD = 4.4613, 0.5
KP0, KP_STEP = 2.0, 1e-5  # request i asks for Kp = KP0 + i * KP_STEP: every value its own
PREFIX = "ufm/rig1"
CONFIG = """\
[daemon]
predict_gains = false
[rt]
fifo_priority = 0
lock_memory = false
prefault_heap_bytes = 0
cpu_dma_latency = false
companion_priority = 0
gc_policy = "default"
"""
UP_TIMEOUT_S = 60.0  # a start, on a loaded machine
QUERY_TIMEOUT_S = 10.0
BUS_EXIT_TIMEOUT_S = 20.0  # the orphaned bus process: its last replies and writes, its session's close


@dataclass
class Tally:
    kills: int = 0
    kills_in_start_up: int = 0
    requests: int = 0
    acknowledged: int = 0
    refused: int = 0
    unanswered: int = 0
    found_unanswered: int = 0  # restarts that ran a set whose reply never came (allowed)
    torn_tails: int = 0  # torn last audit lines after a kill (cut off and said by the next start)
    corrupt: int = 0
    acknowledged_lost: int = 0
    never_acknowledged: int = 0
    refusals: dict[str, int] = field(default_factory=dict)  # reason -> how many
    problems: list[str] = field(default_factory=list)

    def problem(self, counter: str, text: str) -> None:
        setattr(self, counter, getattr(self, counter) + 1)
        self.problems.append(text)


def gains_of(index: int) -> tuple[float, float, float]:
    return (CONFIGURED if index < 0 else (round(KP0 + index * KP_STEP, 10), KI, KD))


class Ledger:
    """What the client knows: every request it sent, by index, and what came back."""

    def __init__(self) -> None:
        self.outcome: dict[int, str] = {}  # index -> "acknowledged", "refused", "unanswered"
        self.sent_s: dict[int, float] = {}  # index -> when it was sent (monotonic)
        self.reply_s: list[float] = []  # how long each acknowledgement took, sent to received
        self.baseline = -1  # the set the last check found kept (-1: the configured gains)
        self.next_index = 0

    def allowed(self) -> dict[tuple[float, float, float], int]:
        """The gains a restart may run, and the request each is: the last acknowledged set (or
        the baseline) and every later one left unanswered."""
        acked = [i for i, o in self.outcome.items() if o == "acknowledged" and i > self.baseline]
        last = max(acked, default=self.baseline)
        allowed = {gains_of(last): last}
        allowed.update({gains_of(i): i for i, o in self.outcome.items() if o == "unanswered" and i > last})
        return allowed


class Daemon:
    def __init__(self, work: Path, round_index: int) -> None:
        self.endpoint = free_loopback_endpoint()
        self.log_path = work / "logs" / f"round-{round_index:04d}.log"
        with open(self.log_path, "w") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "ufmd", "run", "--sim", "--config", str(work / "ufmd.toml"),
                 "--state-dir", str(work / "state"), "--listen", self.endpoint],
                stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def children(self) -> list[int]:
        try:
            with open(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children") as f:
                return [int(pid) for pid in f.read().split()]
        except FileNotFoundError:
            return []

    def kill(self) -> str:
        """SIGKILL the control process; wait for its bus process to finish by itself. Returns a
        problem ("" when none)."""
        children = self.children()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()
        deadline = time.monotonic() + BUS_EXIT_TIMEOUT_S
        while any(_alive(pid) for pid in children):
            if time.monotonic() > deadline:
                for pid in children:
                    _kill_quietly(pid)
                return f"the orphaned bus process did not exit within {BUS_EXIT_TIMEOUT_S:g} s"
            time.sleep(0.01)
        return ""

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _kill_quietly(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


class Client:
    """Zenoh and msgpack, nothing of ufmd's but the session's configuration."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    @classmethod
    def when_up(cls, daemon: Daemon, tally: Tally, round_index: int) -> Client | None:
        """A session with the daemon once it listens (a client session needs its peer up)."""
        deadline = time.monotonic() + UP_TIMEOUT_S
        while time.monotonic() < deadline and daemon.proc.poll() is None:
            try:
                return cls(zenoh.open(session_config("client", connect=(daemon.endpoint,))))
            except zenoh.ZError:
                time.sleep(0.05)
        tally.problems.append(f"round {round_index}: the daemon did not come up (status {daemon.proc.poll()}): "
                              f"{daemon.log()[-2000:]}")
        return None

    def ask(self, key: str, payload: bytes | None = None) -> zenoh.Handler:
        return self.session.get(key, payload=payload, timeout=QUERY_TIMEOUT_S)

    def gains(self, deadline_s: float) -> dict | None:
        """The daemon's answer to a gains get, or None when it does not answer by the deadline."""
        while time.monotonic() < deadline_s:
            reply = first_reply(self.ask(f"{PREFIX}/gains"), deadline_s=min(deadline_s, time.monotonic() + 1.0))
            if reply is not None:
                return reply
            time.sleep(0.05)
        return None

    def close(self) -> None:
        self.session.close()


def first_reply(handler: zenoh.Handler, deadline_s: float) -> dict | None:
    while time.monotonic() < deadline_s:
        answer = poll(handler)
        if answer is not False:
            return answer
        time.sleep(0.002)
    return None


def poll(handler: zenoh.Handler) -> dict | None | bool:
    """The reply if one came, None if the query ended without one, False while it is open."""
    try:
        reply = handler.try_recv()
    except zenoh.ZError:  # closed: no reply will come
        return None
    if reply is None:
        return False
    if reply.ok is None:
        return {"ok": False, "reason": f"zenoh error: {reply.err.payload.to_string()}"}
    return msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)


def push_until(client: Client, ledger: Ledger, tally: Tally, window: int, kill_at_s: float) -> dict[int, zenoh.Handler]:
    """Gain sets, `window` in flight, until `kill_at_s`; returns those still in flight."""
    in_flight: dict[int, zenoh.Handler] = {}
    while time.monotonic() < kill_at_s:
        while len(in_flight) < window:
            index = ledger.next_index
            ledger.next_index += 1
            kp, ki, kd = gains_of(index)
            payload = msgpack.packb({"v": 1, "kp": kp, "ki": ki, "kd": kd, "requester": f"kill9 #{index}"})
            in_flight[index] = client.ask(f"{PREFIX}/gains/set", payload)
            ledger.outcome[index] = "unanswered"
            ledger.sent_s[index] = time.monotonic()
            tally.requests += 1
        for index, handler in list(in_flight.items()):
            answer = poll(handler)
            if answer is not False:
                del in_flight[index]
                settle(ledger, tally, index, answer)
        time.sleep(0.0005)
    return in_flight


def settle(ledger: Ledger, tally: Tally, index: int, answer: dict | None) -> None:
    if answer is None or answer.get("in_doubt"):  # no reply, or one that cannot say whether it was applied
        tally.unanswered += 1
        return
    if answer.get("ok") and tuple(answer["gains"][k] for k in ("kp", "ki", "kd")) == gains_of(index):
        ledger.outcome[index] = "acknowledged"
        ledger.reply_s.append(time.monotonic() - ledger.sent_s[index])
        tally.acknowledged += 1
    else:
        ledger.outcome[index] = "refused"
        tally.refused += 1
        reason = str(answer.get("reason", ""))
        tally.refusals[reason] = tally.refusals.get(reason, 0) + 1


def drain(in_flight: dict[int, zenoh.Handler], ledger: Ledger, tally: Tally) -> None:
    """After the kill and the bus process's exit: what came back came back; the rest is unanswered."""
    deadline = time.monotonic() + QUERY_TIMEOUT_S
    for index, handler in in_flight.items():
        settle(ledger, tally, index, first_reply(handler, deadline))


class StateCheck:
    """The state directory's files, read as the campaign goes (the audit log from where the
    last check left it: what was whole then stays whole)."""

    def __init__(self, state: Path) -> None:
        self.state = state
        self.audit_checked_bytes = 0
        self.accepted: set[int] = set()  # request indices with an "accepted" audit record

    def gains_file(self, tally: Tally, round_index: int) -> tuple[float, float, float] | None:
        path = self.state / "gains.json"
        if not path.exists():
            return CONFIGURED
        try:
            record = json.loads(path.read_text())
            return (record["kp"], record["ki"], record["kd"])
        except (ValueError, KeyError, TypeError) as exc:
            tally.problem("corrupt", f"round {round_index}: gains.json is not a whole record: {exc}")
            return None

    def audit_after_kill(self, tally: Tally, round_index: int) -> bool:
        """Whether the audit log ends in a torn line (each whole line before it is checked)."""
        lines = self._new_lines()
        torn = bool(lines) and not lines[-1].endswith(b"\n")
        for number, line in enumerate(lines[:-1] if torn else lines):
            if not self._record(line):
                if number == len(lines) - 1:
                    torn = True
                else:
                    tally.problem("corrupt", f"round {round_index}: audit.jsonl has a bad line inside: {line[:200]!r}")
        if torn:
            tally.torn_tails += 1
        return torn

    def audit_after_start(self, tally: Tally, round_index: int) -> None:
        """After the restart: every new line whole, and now counted as checked."""
        lines = self._new_lines()
        for line in lines:
            if not line.endswith(b"\n") or not self._record(line):
                tally.problem("corrupt", f"round {round_index}: after the restart, audit.jsonl still has a bad line: "
                                         f"{line[:200]!r}")
                return
            self._note(line)
        self.audit_checked_bytes += sum(len(line) for line in lines)

    def _new_lines(self) -> list[bytes]:
        try:
            with open(self.state / "audit.jsonl", "rb") as f:
                f.seek(self.audit_checked_bytes)
                return f.read().splitlines(keepends=True)
        except FileNotFoundError:
            return []

    @staticmethod
    def _record(line: bytes) -> dict | None:
        try:
            record = json.loads(line)
        except ValueError:
            return None
        return record if isinstance(record, dict) else None

    def _note(self, line: bytes) -> None:
        record = json.loads(line)
        requester = record.get("requester", "")
        if record.get("result") == "accepted" and requester.startswith("kill9 #"):
            self.accepted.add(int(requester.removeprefix("kill9 #")))


def check_restart(daemons: list[Daemon], client: Client, files: StateCheck, ledger: Ledger, tally: Tally,
                  round_index: int, torn: bool, kept_in_file: tuple[float, float, float] | None) -> bool:
    """The restarted daemon (the last of `daemons`, the starts since the kill) against the
    ledger; False when it did not answer."""
    answer = client.gains(time.monotonic() + UP_TIMEOUT_S)
    if answer is None:
        tally.problems.append(f"round {round_index}: the daemon did not answer within {UP_TIMEOUT_S:g} s")
        return False
    if torn and not any("the last record was torn" in d.log() for d in daemons):
        tally.problem("corrupt", f"round {round_index}: a torn audit line, and the start did not say it cut it off")
    files.audit_after_start(tally, round_index)
    running = tuple(answer["gains"][k] for k in ("kp", "ki", "kd"))
    allowed = ledger.allowed()
    last_acked = min(allowed.values())
    if running != kept_in_file:
        tally.problem("acknowledged_lost", f"round {round_index}: the daemon runs {running}, gains.json says {kept_in_file}")
    if running in allowed:
        index = allowed[running]
        if index != last_acked:
            tally.found_unanswered += 1
        ledger.baseline = index
    elif any(gains_of(i) == running for i in ledger.outcome if i < last_acked) or (running == CONFIGURED and last_acked >= 0):
        tally.problem("acknowledged_lost", f"round {round_index}: runs {running}, older than the last acknowledged "
                                           f"{gains_of(last_acked)} (#{last_acked})")
    else:
        tally.problem("never_acknowledged", f"round {round_index}: runs {running}, never acknowledged "
                                            f"(allowed: {sorted(allowed.values())})")
    missing = [i for i, o in ledger.outcome.items() if o == "acknowledged" and i not in files.accepted]
    for index in missing:
        tally.problem("acknowledged_lost", f"round {round_index}: request #{index} was acknowledged, "
                                           "and has no accepted record in audit.jsonl")
        ledger.outcome[index] = "acknowledged, checked"
    return True


def campaign(kills: int, seed: int, window: int, push_s: float, startup_every: int, work: Path, ledger: Ledger) -> Tally:
    rng = random.Random(seed)
    tally = Tally()
    files = StateCheck(work / "state")
    (work / "logs").mkdir(parents=True)
    (work / "ufmd.toml").write_text(CONFIG)
    daemon = Daemon(work, 0)
    client = None
    try:
        client = Client.when_up(daemon, tally, 0)
        if client is None or not check_restart([daemon], client, files, ledger, tally, 0, False, CONFIGURED):
            return tally
        for round_index in range(1, kills + 1):
            in_flight = push_until(client, ledger, tally, window, time.monotonic() + rng.uniform(0.0, push_s))
            torn, kept = kill_and_check(daemon, in_flight, ledger, files, tally, round_index)
            client.close()
            client = None
            daemons = [Daemon(work, round_index)]
            if startup_every and round_index % startup_every == 0:  # this one dies as it starts
                time.sleep(rng.uniform(0.0, 1.0))
                torn_now, kept = kill_and_check(daemons[0], {}, ledger, files, tally, round_index)
                torn = torn or torn_now
                tally.kills_in_start_up += 1
                daemons.append(Daemon(work, round_index + kills))
            daemon = daemons[-1]
            client = Client.when_up(daemon, tally, round_index)
            if client is None or not check_restart(daemons, client, files, ledger, tally, round_index, torn, kept):
                break
    finally:
        if client is not None:
            client.close()
        daemon.kill()
    return tally


def kill_and_check(daemon: Daemon, in_flight: dict[int, zenoh.Handler], ledger: Ledger, files: StateCheck,
                   tally: Tally, round_index: int) -> tuple[bool, tuple[float, float, float] | None]:
    """Kill, settle what was in flight, and read the files as the kill left them: whether the
    audit log ends torn, and the gains gains.json keeps."""
    problem = daemon.kill()
    tally.kills += 1
    if problem:
        tally.problems.append(f"round {round_index}: {problem}")
    drain(in_flight, ledger, tally)
    return files.audit_after_kill(tally, round_index), files.gains_file(tally, round_index)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kills", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--window", type=int, default=4, help="gain sets in flight at once")
    parser.add_argument("--push-s", type=float, default=0.5, help="pushing lasts up to this long before the kill")
    parser.add_argument("--startup-every", type=int, default=10, help="every Nth kill is during the start (0: none)")
    parser.add_argument("--json", action="store_true", help="the tally as one JSON line")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="ufmd-kill9-"))
    started = time.monotonic()
    ledger = Ledger()
    tally = campaign(args.kills, args.seed, args.window, args.push_s, args.startup_every, work, ledger)
    wall_s = time.monotonic() - started
    failed = bool(tally.problems)
    p50_ms, p99_ms = (float(np.percentile(ledger.reply_s, q)) * 1e3 if ledger.reply_s else math.nan for q in (50, 99))
    if args.json:
        print(json.dumps({**asdict(tally), "wall_s": round(wall_s, 1), "reply_p50_ms": round(p50_ms, 2),
                          "reply_p99_ms": round(p99_ms, 2), "work": str(work) if failed else ""}))
    else:
        print(f"kill9: {tally.kills} kills ({tally.kills_in_start_up} while starting), seed {args.seed}, "
              f"window {args.window}, wall time {wall_s:.0f} s")
        print(f"requests {tally.requests}: acknowledged {tally.acknowledged}, refused {tally.refused}, "
              f"unanswered {tally.unanswered}; restarts that ran a set left unanswered: {tally.found_unanswered}; "
              f"torn audit tails cut at start: {tally.torn_tails}")
        for reason, count in sorted(tally.refusals.items(), key=lambda item: -item[1]):
            print(f"  refused {count}: {reason}")
        print(f"acknowledgement after sending ({args.window} in flight): p50 {p50_ms:.1f} ms, p99 {p99_ms:.1f} ms")
        print(f"corrupt files {tally.corrupt}, acknowledged changes lost {tally.acknowledged_lost}, "
              f"values never acknowledged {tally.never_acknowledged}")
        for problem in tally.problems[:20]:
            print(f"  {problem}")
        if failed:
            print(f"logs and state kept in {work}")
    if not failed:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
