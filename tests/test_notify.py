"""sd_notify against a fake NOTIFY_SOCKET that the test binds: READY once the loop runs,
WATCHDOG only while the cycle counter advances, STOPPING on SIGTERM."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

import pytest

from daemon_process import free_port
from ufmd import notify
from ufmd.config import Config
from ufmd.daemon import build_system
from ufmd.inbox import Arm, Start
from ufmd.loop import RealClock
from ufmd.notify import Heartbeat, Notifier, socket_address, watchdog_interval_s
from ufmd.rt import ControlThread, RtConfig

REPO = Path(__file__).resolve().parents[1]
Message = dict[str, str]


class NotifySocket:
    """The systemd end: a datagram socket that collects what the daemon sends."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(socket_address(name))

    def receive_until(self, done: Callable[[Message], bool], deadline_s: float) -> list[Message]:
        """Messages up to and including the first for which `done` holds, within the deadline."""
        seen: list[Message] = []
        end = time.monotonic() + deadline_s
        while (left := end - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                break
            message = dict(line.split("=", 1) for line in data.decode().splitlines())
            seen.append(message)
            if done(message):
                return seen
        raise AssertionError(f"no such message within {deadline_s} s; got {seen}")

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def notify_socket() -> Iterator[NotifySocket]:
    """A path socket in a short temporary directory (AF_UNIX paths are limited to 108 bytes)."""
    with tempfile.TemporaryDirectory(prefix="ufmd-") as directory:
        listener = NotifySocket(os.path.join(directory, "notify"))
        yield listener
        listener.close()


def test_abstract_socket_names_are_reached():
    listener = NotifySocket(f"@ufmd-test-{os.getpid()}")
    try:
        with Notifier.from_environ({"NOTIFY_SOCKET": listener.name}) as notifier:
            notifier.ready("RUNNING")
        assert listener.receive_until(lambda m: True, 5) == [{"READY": "1", "STATUS": "RUNNING"}]
    finally:
        listener.close()


def test_without_notify_socket_nothing_is_sent_and_nothing_fails():
    notifier = Notifier.from_environ({})
    assert not notifier.enabled
    notifier.ready("RUNNING")
    notifier.stopping()


def test_a_vanished_socket_is_logged_once_and_never_raises(notify_socket, caplog):
    notifier = Notifier.from_environ({"NOTIFY_SOCKET": notify_socket.name})
    os.unlink(notify_socket.name)
    with caplog.at_level(logging.WARNING, logger="ufmd.notify"):
        notifier.send("WATCHDOG=1")
        notifier.send("WATCHDOG=1")
    notifier.close()
    assert len([r for r in caplog.records if "sd_notify" in r.message]) == 1


@pytest.mark.parametrize(
    "environ, expected_s",
    [
        ({"WATCHDOG_USEC": "2000000"}, 1.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "123"}, 1.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "456"}, None),  # another process's watchdog
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_is_half_of_watchdog_usec_for_this_process(environ, expected_s):
    assert watchdog_interval_s(environ, pid=123) == expected_s


def test_watchdog_stops_while_the_loop_is_stalled_and_resumes_after(notify_socket):
    system = build_system(Config(), virtual_time=False)
    loop = system.loop
    system.hal.open()
    gate = threading.Event()
    gate.set()
    read = system.hal.read

    def stallable_read(cycle_t_s):
        gate.wait()
        return read(cycle_t_s)

    system.hal.read = stallable_read
    loop.inbox.put(Arm())
    loop.inbox.put(Start())
    loop.apply_inbox()
    stop = threading.Event()
    quiet = RtConfig(fifo_priority=0, lock_memory=False, prefault_heap_bytes=0, gc_policy="default", cpu_dma_latency=False)
    control = ControlThread(loop, RealClock(), quiet, stop.is_set)
    notifier = Notifier.from_environ({"NOTIFY_SOCKET": notify_socket.name})
    heartbeat = Heartbeat(notifier, lambda: loop.stats.cycles, lambda: "RUNNING", interval_s=0.05, watchdog=True)
    try:
        control.start()
        with heartbeat:
            notify_socket.receive_until(lambda m: m.get("WATCHDOG") == "1", 10)
            gate.clear()  # the next hal.read blocks: the loop stalls
            notify_socket.receive_until(lambda m: "stalled" in m.get("STATUS", ""), 10)
            stalled = [notify_socket.receive_until(lambda m: True, 10)[0] for _ in range(3)]
            gate.set()
            notify_socket.receive_until(lambda m: m.get("WATCHDOG") == "1", 10)
    finally:
        gate.set()
        stop.set()
        control.done.wait(10)
        control.join()
        system.hal.close()
        notifier.close()
    assert all("WATCHDOG" not in m and "stalled at cycle" in m["STATUS"] for m in stalled), stalled


def test_daemon_is_ready_after_start_feeds_the_watchdog_and_says_stopping_on_sigterm(notify_socket, tmp_path):
    env = {**os.environ, "NOTIFY_SOCKET": notify_socket.name, "WATCHDOG_USEC": "200000", "PYTHONUNBUFFERED": "1"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "ufmd", "run", "--sim", "--autostart", "--state-dir", str(tmp_path),
         "--listen", f"tcp/127.0.0.1:{free_port()}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env,
    )
    try:
        first = notify_socket.receive_until(lambda m: True, 30)[0]
        fed = notify_socket.receive_until(lambda m: m.get("WATCHDOG") == "1", 10)
        proc.send_signal(signal.SIGTERM)
        stopping = notify_socket.receive_until(lambda m: m.get("STOPPING") == "1", 10)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert first["READY"] == "1" and first["STATUS"].startswith("RUNNING, ")
    assert "cycles" in fed[-1]["STATUS"] and "overruns" in fed[-1]["STATUS"]
    assert stopping[-1]["STATUS"] == "stopping, output safe"
    assert proc.returncode == 0, err
    assert "real time: " in err and "ufmd: stopped, output safe (0 V, confirmed by the sim device)" in out


def test_the_heartbeat_runs_at_its_creators_companion_priority(notify_socket):
    """It takes the GIL each tick: at normal priority, a busy neighbour could preempt it holding it."""
    seen: dict[str, object] = {}

    def creator() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(2))
        except PermissionError:
            seen["refused"] = True
            return
        notifier = Notifier.from_environ({"NOTIFY_SOCKET": notify_socket.name})
        with Heartbeat(notifier, lambda: 0, lambda: "IDLE", interval_s=0.05, watchdog=False) as heartbeat:
            notify_socket.receive_until(lambda m: "STATUS" in m, 10)
            tid = heartbeat._thread.native_id
            seen.update(policy=os.sched_getscheduler(tid), priority=os.sched_getparam(tid).sched_priority)
        notifier.close()

    thread = threading.Thread(target=creator)
    thread.start()
    thread.join(30)
    if seen.get("refused"):
        pytest.skip("SCHED_FIFO refused here")
    assert seen["policy"] & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO and seen["priority"] == 2


def test_a_socket_nobody_reads_never_blocks_the_sender(notify_socket, caplog):
    """A full receive queue would block a plain sendto, and with it the daemon's status lines."""
    notifier = Notifier.from_environ({"NOTIFY_SOCKET": notify_socket.name})
    done = threading.Event()

    def flood() -> None:
        for _ in range(10_000):  # far more than a datagram socket's queue holds
            notifier.send("STATUS=" + "x" * 200)
        done.set()

    with caplog.at_level(logging.WARNING, logger="ufmd.notify"):
        threading.Thread(target=flood, daemon=True).start()
        assert done.wait(30), "the sender blocked on a socket nobody reads"
    notifier.close()
    assert len([r for r in caplog.records if "sd_notify" in r.message]) == 1


def test_ready_waits_for_a_reader_that_fell_behind(notify_socket, monkeypatch):
    """READY=1 is said once: dropped, systemd would kill a healthy daemon at its start timeout."""
    monkeypatch.setattr(notify, "MUST_ARRIVE_WAIT_S", 30.0)  # far beyond the reader's lateness, on any host
    notifier = Notifier.from_environ({"NOTIFY_SOCKET": notify_socket.name})
    for _ in range(1000):  # fill the queue: the rest of these are dropped
        notifier.send("STATUS=filler")
    received: list[dict[str, str]] = []

    def read_late() -> None:
        time.sleep(0.2)  # the reader falls behind while READY=1 is sent
        received.extend(notify_socket.receive_until(lambda m: m.get("READY") == "1", 10))

    reader = threading.Thread(target=read_late)
    reader.start()
    notifier.ready("RUNNING")
    reader.join(15)
    notifier.close()
    assert any(m.get("READY") == "1" for m in received)
