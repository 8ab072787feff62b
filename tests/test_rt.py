"""The real-time set-up: every step's refusal is reported with its reason while the others go
on; the policy lands on the calling thread alone; the collector runs only in slack."""

from __future__ import annotations

import dataclasses
import errno
import gc
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from ufmd.config import Config
from ufmd import rt
from ufmd.daemon import build_system
from ufmd.inbox import Arm, Start
from ufmd.loop import VirtualClock
from ufmd.rt import ControlThread, RealTime, RtConfig, RtReport, SlackCollector, Step, lock_main_heap



def quiet(**steps: object) -> RtConfig:
    """Only the steps named: nothing process-wide that would outlive a test unless asked for."""
    off = RtConfig(fifo_priority=0, lock_memory=False, prefault_heap_bytes=0, gc_policy="default", cpu_dma_latency=False,
                   companion_priority=0)
    return dataclasses.replace(off, **steps)


class FakeLibc:
    """Stands in for the C library; `refuse` maps a call name to the OSError it raises."""

    def __init__(self, refuse: dict[str, OSError] | None = None) -> None:
        self.refuse = refuse or {}
        self.calls: list[str] = []

    def _call(self, name: str) -> None:
        self.calls.append(name)
        if name in self.refuse:
            raise self.refuse[name]

    def mlockall(self) -> None:
        self._call("mlockall")

    def munlockall(self) -> None:
        self._call("munlockall")

    def mallopt(self, param: int, value: int) -> None:
        self._call("mallopt")

    def mlock(self, address: int, length: int) -> None:
        self._call("mlock")


def apply_in_thread(setup: RealTime) -> RtReport:
    """Enter and leave `setup` in a thread of its own, as the control thread does."""
    reports: list[RtReport] = []

    def body() -> None:
        with setup as entered:
            reports.append(entered.report)

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=30)
    assert not thread.is_alive() and reports, "the set-up did not finish"
    return reports[0]


def step(report: RtReport, key: str) -> Step:
    return next(s for s in report.steps if s.key == key)


def test_refused_fifo_says_what_grants_it(monkeypatch):
    def refuse(*_):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(rt.os, "sched_setscheduler", refuse)
    report = apply_in_thread(RealTime(quiet(fifo_priority=70)))
    fifo = step(report, "fifo")
    assert fifo.outcome == "refused" and "needs CAP_SYS_NICE or LimitRTPRIO>=70" in fifo.detail
    assert not report.fifo
    assert "NOT obtained: SCHED_FIFO 70 (Operation not permitted; needs CAP_SYS_NICE" in report.summary()
    assert report.short() == "real time 0/1 (not: SCHED_FIFO 70)"


def test_affinity_to_a_missing_cpu_is_refused_and_names_the_cpus_there_are():
    missing = max(os.sched_getaffinity(0)) + 1000
    report = apply_in_thread(RealTime(quiet(cpus=(missing,))))
    affinity = step(report, "affinity")
    assert affinity.outcome == "refused"
    assert f"this machine has CPUs {sorted(os.sched_getaffinity(0))}" in affinity.detail


@pytest.mark.parametrize(
    "error, hint",
    [
        (OSError(errno.EPERM, "Operation not permitted"), "needs CAP_IPC_LOCK"),
        (OSError(errno.ENOMEM, "Cannot allocate memory"), "exceeds RLIMIT_MEMLOCK (LimitMEMLOCK=infinity)"),
    ],
)
def test_refused_memory_lock_is_reported_and_not_undone(error, hint):
    libc = FakeLibc({"mlockall": error})
    report = apply_in_thread(RealTime(quiet(lock_memory=True), libc=libc))
    mlock = step(report, "mlock")
    assert mlock.outcome == "refused" and hint in mlock.detail
    assert "munlockall" not in libc.calls


def test_obtained_memory_lock_is_released_on_exit():
    libc = FakeLibc()
    report = apply_in_thread(RealTime(quiet(lock_memory=True, prefault_heap_bytes=1 << 20), libc=libc))
    assert step(report, "mlock").outcome == "obtained" and step(report, "prefault").outcome == "obtained"
    assert libc.calls == ["mlockall", "mallopt", "mallopt", "munlockall"]


def test_refused_malloc_tuning_leaves_the_heap_unprefaulted():
    libc = FakeLibc({"mallopt": OSError("mallopt(-1, -1) refused")})
    report = apply_in_thread(RealTime(quiet(prefault_heap_bytes=1 << 20), libc=libc))
    prefault = step(report, "prefault")
    assert prefault.outcome == "refused" and "malloc tuning refused" in prefault.detail


def test_missing_latency_device_is_reported(tmp_path):
    setup = RealTime(quiet(cpu_dma_latency=True), dma_latency_path=tmp_path / "none")
    dma = step(apply_in_thread(setup), "dma_latency")
    assert dma.outcome == "refused" and "no PM QoS device" in dma.detail


def test_unwritable_latency_device_names_the_udev_rule(tmp_path, monkeypatch):
    def refuse(*_):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(rt.os, "open", refuse)
    dma, fd = rt.hold_dma_latency(tmp_path / "dev")
    monkeypatch.undo()
    assert fd is None
    assert dma.outcome == "refused" and "systemd/60-ufmd.rules" in dma.detail


def descriptors_on(path: Path) -> list[int]:
    """This process's open file descriptors on `path`."""
    target = os.path.realpath(path)
    return [int(fd) for fd in os.listdir("/proc/self/fd") if os.path.realpath(f"/proc/self/fd/{fd}") == target]


def test_latency_request_is_zero_and_held_while_the_set_up_lasts(tmp_path):
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    setup = RealTime(quiet(cpu_dma_latency=True), dma_latency_path=device)
    held: list[int] = []

    def body() -> None:
        with setup:
            held.extend(descriptors_on(device))

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=30)
    assert device.read_bytes() == b"\0\0\0\0"
    assert len(held) == 1
    assert descriptors_on(device) == []


def test_everything_refused_still_runs_the_loop(monkeypatch):
    def refuse(*_):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(rt.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(rt.os, "sched_setaffinity", refuse)
    system = build_system(Config(), virtual_time=True)
    system.hal.open()
    loop = system.loop
    for command in (Arm(), Start()):
        loop.inbox.put(command)
    loop.apply_inbox()
    control = ControlThread(loop, VirtualClock(), quiet(fifo_priority=50, cpus=(0,)), lambda: False, max_cycles=100)
    report = control.start()
    assert control.done.wait(30)
    control.join()
    system.hal.close()
    assert [s.outcome for s in report.steps if s.key in ("fifo", "affinity")] == ["refused", "refused"]
    assert loop.stats.cycles == 100


def test_fifo_and_affinity_land_on_the_calling_thread_alone():
    cpu = max(os.sched_getaffinity(0))
    seen: dict[str, object] = {}

    def body() -> None:
        with RealTime(quiet(fifo_priority=10, cpus=(cpu,))) as setup:
            tid = threading.get_native_id()
            seen.update(report=setup.report, policy=os.sched_getscheduler(tid), cpus=os.sched_getaffinity(tid))

    main_policy, main_cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=30)
    if not seen["report"].fifo:
        pytest.skip(f"SCHED_FIFO refused here: {seen['report'].summary()}")
    assert seen["policy"] == os.SCHED_FIFO and seen["cpus"] == {cpu}
    assert os.sched_getscheduler(0) == main_policy and os.sched_getaffinity(0) == main_cpus


def test_slack_policy_freezes_then_gives_the_collector_back():
    assert gc.isenabled()
    inside: dict[str, object] = {}

    def body() -> None:
        with RealTime(quiet(gc_policy="slack")) as setup:
            inside.update(enabled=gc.isenabled(), frozen=gc.get_freeze_count(), slack=setup.in_slack, report=setup.report)

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=30)
    assert inside["enabled"] is False and inside["frozen"] > 0
    assert isinstance(inside["slack"], SlackCollector)
    assert "objects frozen" in step(inside["report"], "gc").detail
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_slack_collector_follows_the_thresholds():
    collector = SlackCollector()
    gc.disable()
    try:
        gc.collect()
        threshold0 = gc.get_threshold()[0]
        garbage = [[] for _ in range(threshold0 + 10)]
        assert gc.get_count()[0] >= threshold0
        collector()
        assert gc.get_count()[0] < threshold0
        del garbage
    finally:
        gc.enable()


def test_the_loop_calls_in_slack_once_per_cycle():
    system = build_system(Config(), virtual_time=True)
    system.hal.open()
    calls: list[int] = []
    system.loop.run(VirtualClock(), lambda: False, max_cycles=25, in_slack=lambda: calls.append(system.loop.stats.cycles))
    system.hal.close()
    assert calls == list(range(1, 26))


def test_the_other_threads_run_below_the_loop_and_go_back_on_exit():
    """A thread at normal priority that holds the GIL must not be preempted by a neighbour."""
    other = threading.Thread(target=threading.Event().wait, args=(30,), daemon=True)
    other.start()
    seen: dict[str, object] = {}

    def body() -> None:
        with RealTime(quiet(fifo_priority=10, companion_priority=3)) as setup:
            seen.update(report=setup.report, policy=os.sched_getscheduler(other.native_id),
                        priority=os.sched_getparam(other.native_id).sched_priority,
                        own=os.sched_getparam(threading.get_native_id()).sched_priority)

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=30)
    if not seen["report"].fifo:
        pytest.skip(f"SCHED_FIFO refused here: {seen['report'].summary()}")
    assert step(seen["report"], "companions").outcome == "obtained"
    assert seen["policy"] == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK and seen["priority"] == 3 and seen["own"] == 10
    assert os.sched_getscheduler(other.native_id) == os.SCHED_OTHER  # given back with the set-up
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_refused_companions_are_reported_and_leave_every_thread_alone(monkeypatch):
    real = os.sched_setscheduler

    def refuse_others(tid, policy, param):
        if tid != threading.get_native_id() and policy != os.SCHED_OTHER:
            raise PermissionError(errno.EPERM, "Operation not permitted")
        real(tid, policy, param)

    monkeypatch.setattr(rt.os, "sched_setscheduler", refuse_others)
    report = apply_in_thread(RealTime(quiet(fifo_priority=10, companion_priority=3)))
    if not report.fifo:
        pytest.skip(f"SCHED_FIFO refused here: {report.summary()}")
    companions = step(report, "companions")
    assert companions.outcome == "refused" and "needs CAP_SYS_NICE or LimitRTPRIO>=3" in companions.detail
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_a_loop_refused_fifo_never_has_its_companions_above_it(monkeypatch):
    def refuse(*_):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(rt.os, "sched_setscheduler", refuse)
    report = apply_in_thread(RealTime(quiet(fifo_priority=10, companion_priority=3)))
    assert step(report, "fifo").outcome == "refused" and step(report, "companions").outcome == "off"


@pytest.mark.parametrize("companion", [-1, 99])
def test_a_companion_priority_out_of_range_is_refused(companion):
    with pytest.raises(ValueError, match="companion_priority"):
        RtConfig(companion_priority=companion)


@pytest.mark.parametrize("fifo, companion, expected", [(10, 10, "SCHED_FIFO 9"), (10, 3, "SCHED_FIFO 3"), (1, 1, None)])
def test_the_companions_always_stay_below_the_loop(fifo, companion, expected):
    report = apply_in_thread(RealTime(quiet(fifo_priority=fifo, companion_priority=companion)))
    if not report.fifo:
        pytest.skip(f"SCHED_FIFO refused here: {report.summary()}")
    companions = step(report, "companions")
    if expected is None:  # no priority is left below the loop's
        assert companions.outcome == "off"
    else:
        assert companions.outcome == "obtained" and expected in companions.label


def test_no_fifo_for_the_loop_means_none_for_the_others():
    assert RtConfig(fifo_priority=0).companion_priority == 1  # accepted, and unused:
    report = apply_in_thread(RealTime(quiet(fifo_priority=0, companion_priority=1)))
    assert step(report, "companions").outcome == "off"


def _heap_probe(mode: str) -> dict:
    probe = Path(__file__).with_name("heap_probe.py")
    done = subprocess.run([sys.executable, str(probe), mode], capture_output=True, text=True, timeout=60, check=True)
    return json.loads(done.stdout)


def test_locking_the_heap_makes_its_untouched_pages_resident_before_the_loop_needs_them():
    """40 MB of heap blocks never written: writing them faults every page in (about 10,000
    faults) unless the heap was locked resident first."""
    locked, unlocked = _heap_probe("lock"), _heap_probe("none")
    if locked["done"].startswith("NOT locked"):
        pytest.skip(f"the heap cannot be locked here: {locked['done']}")
    assert "MiB locked resident" in locked["done"]
    assert unlocked["faults"] > 5_000
    assert locked["faults"] < unlocked["faults"] / 10


def test_the_heap_lock_says_why_it_was_refused(tmp_path):
    maps = tmp_path / "maps"
    maps.write_text("55d0c0000000-55d0c0100000 rw-p 00000000 00:00 0                          [heap]\n")
    refused = FakeLibc({"mlock": OSError(errno.ENOMEM, "Cannot allocate memory")})
    assert lock_main_heap(RtConfig(), refused, maps) == "NOT locked: Cannot allocate memory; exceeds RLIMIT_MEMLOCK"
    assert lock_main_heap(RtConfig(lock_memory=False), refused, maps) == "off"
    assert lock_main_heap(RtConfig(), FakeLibc(), maps) == "1.0 MiB locked resident"
