""""Accepted" means kept: a gain set is on disk before the loop applies it and before its reply
says ok; one that cannot be saved is refused with the reason and changes nothing; no write is
dropped silently; one daemon per state directory; a torn last record is found at start; and
kill -9 at random points loses nothing acknowledged (the short form of bench/kill9.py)."""

from __future__ import annotations

import collections
import contextlib
import ctypes
import errno
import json
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Iterator

import pytest

from daemon_process import REPO, DaemonProcess, free_port, running_daemon, wait_for
from rig import sim_system
from ufmd import messages
from ufmd.bus_link import BusLink
from ufmd.link import Link
from ufmd.pid import GainBounds, PidGains
from ufmd.store import IoWorker, StateDirInUse, StateStore

OLD = PidGains(6.0, 4.4613, 0.5)
NEW = PidGains(5.0, 4.0, 0.6)
DEADLINE_S = 30.0


class HeldStore(StateStore):
    """A state store whose writes wait until the test lets them go (a slow disk)."""

    def __init__(self, state_dir: Path) -> None:
        super().__init__(state_dir)
        self.writing = threading.Event()
        self.release = threading.Event()
        self.loop_gains_when_saved: list[PidGains] = []
        self.loop = None

    def save_gains(self, gains: PidGains, requester: str = "") -> None:
        self.writing.set()
        assert self.release.wait(DEADLINE_S)
        super().save_gains(gains, requester)
        self.loop_gains_when_saved.append(self.loop.pid.gains)

    def append_audit(self, records: list[dict]) -> None:
        self.writing.set()
        assert self.release.wait(DEADLINE_S)
        super().append_audit(records)


class LinkedLoop:
    """A loop on the simulated rig with its bus link, the bus's end of the link in the test's
    hands, and the state directory's writer: cycled by the test, in virtual time."""

    def __init__(self, store: StateStore, depth: int = 4096) -> None:
        self.system = sim_system()
        self.loop = self.system.loop
        self.io = IoWorker(store, depth)
        self.io.start()
        ours, theirs = Link.pair()
        self.bus_end = Link(theirs)
        self.link = BusLink(self.loop, 16, self.io.save_gains)
        self.link.attach(ours)
        self.loop.slack = self.link.poll

    def ask_gains(self, request_id: int, gains: PidGains) -> None:
        self.bus_end.send({"kind": "request", "id": request_id, "command": "gains", "gains": messages.gains_map(gains),
                           "requester": "test"})

    def replies(self) -> dict[int, dict]:
        """The replies on the bus's end so far, by request id."""
        found = {}
        message = self.bus_end.receive_nowait()
        while message is not None:
            if message["kind"] == "reply":
                found[message["id"]] = message
            message = self.bus_end.receive_nowait()
        return found

    def cycle_until(self, predicate, what: str):
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            self.loop.cycle()
            value = predicate()
            if value:
                return value
        raise AssertionError(f"{what}: not within {DEADLINE_S} s")

    def close(self) -> None:
        self.io.close()
        self.system.hal.close()


@contextlib.contextmanager
def held_rig(tmp_path: Path, depth: int = 4096) -> Iterator[tuple[HeldStore, LinkedLoop]]:
    """A linked loop whose state directory holds every write until the test lets it go."""
    store = HeldStore(tmp_path)
    rig = LinkedLoop(store, depth)
    store.loop = rig.loop
    try:
        yield store, rig
    finally:
        store.release.set()
        rig.close()


def test_a_gain_set_is_answered_once_saved_and_applied_only_after_the_save(tmp_path):
    with held_rig(tmp_path) as (store, rig):
        rig.ask_gains(1, NEW)
        rig.cycle_until(store.writing.is_set, "the save started")
        for _ in range(100):  # the disk holds the write: the loop runs on, nothing is answered
            rig.loop.cycle()
        assert rig.replies() == {} and rig.loop.pid.gains == OLD and not store.gains_path.exists()
        store.release.set()
        reply = rig.cycle_until(lambda: rig.replies().get(1), "the reply")
        assert reply["ok"] and rig.loop.pid.gains == NEW
        assert store.loop_gains_when_saved == [OLD]  # on disk while the loop still ran the old gains
        assert store.load_gains(rig.system.config.gain_bounds).gains == NEW


def test_a_full_writer_queue_refuses_with_the_reason_and_gain_sets_apply_in_order(tmp_path):
    with held_rig(tmp_path, depth=1) as (store, rig):
        rig.ask_gains(1, PidGains(5.0, 4.0, 0.6))
        rig.cycle_until(store.writing.is_set, "the first save started")  # taken off the queue
        rig.ask_gains(2, PidGains(5.5, 4.0, 0.6))  # waits in the queue
        rig.ask_gains(3, PidGains(4.5, 4.0, 0.6))  # finds it full
        refused = rig.cycle_until(lambda: rig.replies().get(3), "the refusal")
        assert not refused["ok"] and "the state directory's writer is behind with earlier requests" in refused["detail"]
        assert rig.io.refused == 1
        store.release.set()
        replies: dict[int, dict] = {}
        rig.cycle_until(lambda: replies.update(rig.replies()) or len(replies) == 2, "both replies")
        assert replies[1]["ok"] and replies[2]["ok"] and replies[1]["gains_revision"] < replies[2]["gains_revision"]
        assert rig.loop.pid.gains == PidGains(5.5, 4.0, 0.6)
        assert store.load_gains(rig.system.config.gain_bounds).gains == PidGains(5.5, 4.0, 0.6)


def test_a_reply_the_link_cannot_take_waits_and_holds_new_requests_back(tmp_path):
    rig = LinkedLoop(StateStore(tmp_path))
    try:
        rig.ask_gains(1, NEW)
        padding = 0
        while rig.link.link.send({"kind": "status", "padding": "x" * 1000}):  # the bus reads nothing for now
            padding += 1
            assert padding < 100_000
        rig.cycle_until(lambda: rig.loop.pid.gains == NEW, "the first set applied")
        rig.ask_gains(2, PidGains(4.0, 3.0, 0.7))
        for _ in range(50):
            rig.loop.cycle()
        assert rig.loop.pid.gains == NEW  # not taken while the first reply waits
        reply = rig.cycle_until(lambda: rig.replies().get(1), "the first reply, once the bus reads")
        assert reply["ok"]
        rig.cycle_until(lambda: rig.replies().get(2), "the second reply")
        assert rig.loop.pid.gains == PidGains(4.0, 3.0, 0.7)
    finally:
        rig.close()


def test_at_the_end_a_gain_set_being_saved_is_said_in_doubt_never_not_applied(tmp_path):
    with held_rig(tmp_path) as (store, rig):
        rig.ask_gains(1, NEW)
        rig.cycle_until(store.writing.is_set, "the save started")
        rig.link.close(saves_timeout_s=0.0)
        reply = rig.replies()[1]
        assert not reply["ok"] and reply["in_doubt"] and "the next start may use them" in reply["detail"]
        store.release.set()
        rig.io.close()
        assert store.load_gains(rig.system.config.gain_bounds).gains == NEW


def test_a_gain_save_interns_no_string(tmp_path, monkeypatch):
    """pathlib interns every name it parses. A temporary's name parsed and dropped at each save
    made the interpreter's table of interned strings take a new entry per accepted gain set,
    until, about 20,000 sets into a soak, the table grew by 1.9 MiB at once."""
    store = StateStore(tmp_path)
    store.save_gains(OLD, "first")
    real_intern = sys.intern
    interned: list[str] = []
    monkeypatch.setattr(sys, "intern", lambda text: interned.append(text) or real_intern(text))
    for k in range(5):
        store.save_gains(PidGains(2.0 + k, 0.5, 1.0), "soak")
    assert interned == []
    assert store.load_gains(GainBounds()).gains == PidGains(6.0, 0.5, 1.0)


def test_a_gain_set_a_full_disk_cannot_keep_is_refused_with_the_reason_and_changes_nothing(tmp_path, monkeypatch):
    store = StateStore(tmp_path)
    store.save_gains(OLD, "before")
    kept = store.gains_path.read_bytes()
    rig = LinkedLoop(store)
    real_fsync = os.fsync

    def full(fd: int) -> None:
        if threading.current_thread().name == "ufmd-io":
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", full)
    try:
        rig.ask_gains(1, NEW)
        reply = rig.cycle_until(lambda: rig.replies().get(1), "the reply")
        assert not reply["ok"]
        assert reply["detail"].startswith("not saved, so not applied: ") and "No space left on device" in reply["detail"]
        assert rig.loop.pid.gains == OLD and rig.loop.supervisor.state.name == "RUNNING"
        assert store.gains_path.read_bytes() == kept and os.listdir(tmp_path) == ["gains.json"]  # no half file left
    finally:
        rig.close()


def test_an_audit_write_that_fails_is_cut_back_and_leaves_no_torn_record(tmp_path, monkeypatch):
    store = StateStore(tmp_path)
    store.append_audit([{"n": 1}])
    before = store.audit_path.read_bytes()
    real_write = os.write

    def half_then_full(fd: int, data) -> int:
        if len(data) > 4:
            return real_write(fd, bytes(data[: len(data) // 2]))
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", half_then_full)
    with pytest.raises(OSError, match="No space left on device") as failure:
        store.append_audit([{"n": 2, "text": "x" * 100}])
    monkeypatch.undo()
    assert failure.value.filename == str(store.audit_path)
    assert store.audit_path.read_bytes() == before


def test_audit_records_hold_the_bus_back_when_the_queue_is_full_and_none_is_dropped(tmp_path):
    store = HeldStore(tmp_path)
    io = IoWorker(store, depth=1)
    io.start()
    try:
        first = io.audit({"n": 1})
        assert store.writing.wait(DEADLINE_S)  # taken off the queue, held by the disk
        second = io.audit({"n": 2})  # fills the queue
        third: list = []
        waiter = threading.Thread(target=lambda: third.append(io.audit({"n": 3})))
        waiter.start()
        waiter.join(0.2)
        assert waiter.is_alive() and not third  # held back, not dropped
        store.release.set()
        waiter.join(DEADLINE_S)
        assert third[0].wait(DEADLINE_S) and first.done() and second.done()
        assert not (first.error or second.error or third[0].error)
        assert [json.loads(line)["n"] for line in store.audit_path.read_text().splitlines()] == [1, 2, 3]
    finally:
        store.release.set()
        io.close()


@pytest.mark.parametrize("tail", [
    b'{"n":3,"res',  # a write cut short: no newline at the end
    b"\0\0\0\0\n",  # a power loss: the last block came back as zeros
])
def test_a_torn_last_audit_record_is_cut_off_kept_aside_and_said(tmp_path, tail):
    store = StateStore(tmp_path)
    whole = b'{"n":1}\n{"n":2}\n'
    store.audit_path.write_bytes(whole + tail)
    said = store.cut_torn_audit()
    assert f"{store.audit_path}: the last record was torn ({len(tail)} bytes at byte {len(whole)}" in said
    assert store.audit_path.read_bytes() == whole
    assert (tmp_path / "audit.jsonl.torn").read_bytes().startswith(tail.rstrip(b"\n"))
    store.append_audit([{"n": 3}])
    assert [json.loads(line)["n"] for line in store.audit_path.read_text().splitlines()] == [1, 2, 3]


def test_a_whole_or_missing_audit_log_is_left_as_it_is(tmp_path):
    store = StateStore(tmp_path)
    assert store.cut_torn_audit() == ""
    store.audit_path.write_bytes(b'{"n":1}\n')
    assert store.cut_torn_audit() == "" and store.audit_path.read_bytes() == b'{"n":1}\n'


def test_the_daemon_cuts_a_torn_audit_record_at_start_and_goes_on_with_whole_lines(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    whole, torn = b'{"key":"k","result":"accepted"}\n', b'{"key":"k","res'
    (state / "audit.jsonl").write_bytes(whole + torn)
    with running_daemon(tmp_path, state_dir=state) as daemon, daemon.client() as client:
        assert client.set_gains(NEW, requester="after")["ok"]
        assert f"audit.jsonl: the last record was torn ({len(torn)} bytes at byte {len(whole)}" in daemon.output()
    records = [json.loads(line) for line in (state / "audit.jsonl").read_text().splitlines()]
    assert records[0] == {"key": "k", "result": "accepted"} and records[-1]["requester"] == "after"


def test_one_daemon_per_state_directory(tmp_path):
    state = tmp_path / "state"
    with running_daemon(tmp_path, state_dir=state) as first, first.client() as client:
        second = DaemonProcess(["--sim", "--listen", f"tcp/127.0.0.1:{free_port()}", "--state-dir", str(state)],
                               "", tmp_path / "second.log")
        try:
            assert second.proc.wait(DEADLINE_S) == 2
        finally:
            second.stop()
        said = second.output()
        assert f"state directory {state} is in use by another ufmd (pid {first.proc.pid}; it holds {state}/lock)" in said
        assert client.status()["state"] == "RUNNING" and client.set_gains(NEW)["ok"]


def test_a_second_store_on_a_locked_directory_is_refused_with_the_holder(tmp_path):
    StateStore(tmp_path).prepare()
    with pytest.raises(StateDirInUse, match=f"in use by another ufmd \\(pid {os.getpid()};"):
        StateStore(tmp_path).prepare()


CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH, CAP_FOWNER = 1, 2, 3
PR_CAPBSET_DROP = 24


def _without_file_overrides() -> None:
    """In the child, before the exec: root without the capabilities that ignore file modes (if
    that is refused, the test sees it in the daemon's effective set, and skips)."""
    libc = ctypes.CDLL(None)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH, CAP_FOWNER):
        libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0)


def _make_read_only(directory: Path, read_only: bool) -> None:
    for path in [directory, *directory.iterdir()]:
        mode = path.stat().st_mode
        write = stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH
        path.chmod(mode & ~write if read_only else mode | stat.S_IWUSR)


def test_a_read_only_state_directory_refuses_a_gain_set_with_the_reason_and_changes_nothing(tmp_path):
    state = tmp_path / "state"
    as_root = os.geteuid() == 0
    with running_daemon(tmp_path, state_dir=state, preexec_fn=_without_file_overrides if as_root else None) as daemon, \
            daemon.client() as client:
        capabilities = Path(f"/proc/{daemon.proc.pid}/status").read_text()
        effective = int(next(line for line in capabilities.splitlines() if line.startswith("CapEff:")).split()[1], 16)
        if effective & (1 << CAP_DAC_OVERRIDE):
            pytest.skip("the daemon still ignores file modes (CAP_DAC_OVERRIDE could not be dropped)")
        assert client.set_gains(NEW, requester="before")["ok"]
        kept = (state / "gains.json").read_bytes()
        audit = (state / "audit.jsonl").read_bytes()
        _make_read_only(state, True)
        try:
            answer = client.set_gains(PidGains(4.0, 3.0, 0.7), requester="refused")
            status = client.status()
        finally:
            _make_read_only(state, False)
        assert answer["ok"] is False and answer["gains"] == messages.gains_map(NEW)
        assert answer["reason"].startswith("not saved, so not applied: ") and "Permission denied" in answer["reason"]
        assert "the audit record was not saved: " in answer["audit_error"]
        assert status["gains"] == messages.gains_map(NEW) and status["state"] == "RUNNING"
        assert (state / "gains.json").read_bytes() == kept and (state / "audit.jsonl").read_bytes() == audit
        assert client.set_gains(PidGains(4.0, 3.0, 0.7), requester="after")["ok"]  # writable again: kept again


BURST = 2000


def test_a_burst_of_gain_sets_is_answered_and_every_accepted_one_has_its_audit_record(tmp_path):
    state = tmp_path / "state"
    with running_daemon(tmp_path, state_dir=state) as daemon, daemon.client(timeout_s=60.0) as client:
        def gains(i: int) -> PidGains:
            return PidGains(2.0 + i * 1e-3, 4.0, 0.6)

        handles = [client.session.get(client.keys.gains_set, timeout=60.0, payload=messages.encode(
            {"v": 1, **messages.gains_map(gains(i)), "requester": f"burst #{i}"}, "msgpack")) for i in range(BURST)]
        answers = {}
        for i, handle in enumerate(handles):
            for reply in handle:
                answers[i] = messages.decode(reply.ok.payload.to_bytes(), 1 << 20)[0]
                break
        status = client.status()
    assert len(answers) == BURST  # every request answered
    accepted = {i for i, a in answers.items() if a["ok"]}
    refused = {i: a["reason"] for i, a in answers.items() if not a["ok"]}
    assert accepted and all(refused.values())  # a refusal says why
    busy = {i for i, reason in refused.items() if "requests waiting; try again" in reason}  # refused on arrival
    assert status["bus"]["refused_busy"] == len(busy)
    audit = [json.loads(line) for line in (state / "audit.jsonl").read_text().splitlines()]
    by_requester = {record["requester"]: record["result"] for record in audit}
    assert all(by_requester.get(f"burst #{i}") == "accepted" for i in accepted)
    assert all(by_requester.get(f"burst #{i}") == "rejected" for i in set(refused) - busy), collections.Counter((refused[i][:60], by_requester.get(f"burst #{i}")) for i in set(refused) - busy)
    last = gains(max(accepted))
    assert status["gains"] == messages.gains_map(last)
    assert StateStore(state).load_gains(GainBounds()).gains == last


def test_kill_9_at_random_points_loses_no_acknowledged_change():
    """The short form of bench/kill9.py (README, "State and durability", for the long one)."""
    run = subprocess.run([sys.executable, "bench/kill9.py", "--kills", "20", "--seed", "7", "--startup-every", "5",
                          "--json"], capture_output=True, text=True, timeout=600, cwd=REPO)
    tally = json.loads(run.stdout.splitlines()[-1])
    assert run.returncode == 0 and tally["problems"] == [], (tally, run.stderr[-2000:])
    assert tally["kills"] == 24 and tally["kills_in_start_up"] == 4 and tally["acknowledged"] > 0
    assert tally["corrupt"] == tally["acknowledged_lost"] == tally["never_acknowledged"] == 0
