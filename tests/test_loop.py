from __future__ import annotations

import time

import numpy as np
import pytest

from rig import run_cycles, sim_system
from ufmd.inbox import SetGains, SetReference
from ufmd.loop import RealClock, TelemetryRing, VirtualClock
from ufmd.pid import HEURISTIC_GAINS
from ufmd.reference import step


def test_virtual_clock_runs_the_grid_exactly():
    system = sim_system()
    clock = VirtualClock()
    system.loop.run(clock, lambda: False, max_cycles=500)
    s = system.loop.stats
    assert s.cycles == 500 and s.overruns == 0 and s.missed_periods == 0
    assert clock.now_ns() == 500 * system.loop.period_ns
    t = system.loop.telemetry.since(0)["t_s"]
    np.testing.assert_allclose(np.diff(t), 0.01)


@pytest.mark.parametrize("policy, expect_index_jump", [("skip", True), ("catch-up", False)])
def test_a_late_wake_skips_or_catches_up_and_is_counted(policy, expect_index_jump):
    import dataclasses

    from ufmd.config import LoopConfig

    system = sim_system(loop=dataclasses.replace(LoopConfig(), overrun_policy=policy))
    loop = system.loop
    clock = VirtualClock()
    read = system.hal.read
    stalled = []

    def stall_once(cycle_t_s):
        if loop.cycle_index == 50 and not stalled:
            stalled.append(True)
            clock.advance(loop.period_ns * 7 // 2)  # the cycle takes 3.5 periods
        return read(cycle_t_s)

    system.hal.read = stall_once
    loop.run(clock, lambda: False, max_cycles=100)
    s = loop.stats
    # Woken 2.5 periods after the next deadline: the slots of cycles 51 and 52 are gone.
    assert s.missed_periods == 2
    assert s.recent()[0].max() == loop.period_ns * 5 // 2  # the wake latency says how late
    t = loop.telemetry.since(0)["t_s"]
    gaps = np.round(np.diff(t) / 0.01).astype(int)
    if expect_index_jump:
        assert sorted(set(gaps)) == [1, 3]  # the grid goes on where it would have been
        assert s.cycles == 100 - 2
        assert s.overruns == 1
    else:
        assert set(gaps) == {1}  # every period is run, back to back until on time again
        assert s.cycles == 100
        assert s.overruns == 3  # the stalled cycle and the two that ended past their slot


def test_real_clock_sleeps_to_absolute_deadlines():
    system = sim_system()
    period_s = system.loop.period_s
    cycles = 20
    started = time.monotonic()
    system.loop.run(RealClock(), lambda: False, max_cycles=cycles)
    elapsed = time.monotonic() - started
    assert elapsed >= cycles * period_s  # the first deadline is one period after the start
    stats = system.loop.stats
    wake, _ = stats.recent()
    assert stats.cycles + stats.missed_periods == cycles  # a loaded machine may skip a slot
    assert np.all(wake >= 0)


def test_telemetry_ring_wraps_and_reports_sequence_numbers():
    ring = TelemetryRing(16)
    for i in range(40):
        ring.row.t_s, ring.row.y_rad = i * 0.01, float(i)
        ring.push()
    got = ring.since(0)
    # 24's slot is the one the next push writes over: a reader in another process could see it torn
    assert list(got["seq"]) == list(range(25, 40))
    assert list(got["y_rad"]) == [float(i) for i in range(25, 40)]
    assert list(ring.since(35)["seq"]) == list(range(35, 40))


def test_gains_apply_at_a_cycle_boundary_and_the_reply_says_which():
    system = sim_system()
    loop = system.loop
    run_cycles(loop, 200)
    reply = loop.inbox.put(SetGains(HEURISTIC_GAINS))
    assert not reply.wait(0)  # nothing happens between cycles by itself
    loop.cycle()
    assert reply.ok and reply.cycle == 201
    assert loop.pid.gains == HEURISTIC_GAINS


def test_gain_change_mid_run_does_not_jump_the_output():
    system = sim_system()
    loop = system.loop
    run_cycles(loop, 400)  # settled on +0.3 rad
    loop.inbox.put(SetGains(HEURISTIC_GAINS))
    run_cycles(loop, 3)
    u = loop.telemetry.since(loop.telemetry.seq - 6)["u_volts"]
    assert np.max(np.abs(np.diff(u))) < 0.05


def test_a_new_reference_starts_from_its_own_time_zero():
    system = sim_system()
    loop = system.loop
    run_cycles(loop, 300)
    loop.inbox.put(SetReference(step(-0.1, at_s=0.5)))
    run_cycles(loop, 1)  # applied after this cycle's write
    run_cycles(loop, 100)
    r = loop.telemetry.since(loop.telemetry.seq - 100)["r_rad"]
    assert r[0] == 0.0 and r[-1] == -0.1
    assert np.count_nonzero(r == 0.0) == 50


def test_the_loops_events_are_bounded_keep_the_first_and_the_daemon_says_how_many_it_dropped(caplog):
    """A main thread that stops taking the loop's events (its stdout blocked, say) costs at most
    the queue's capacity: a flood of gain sets after a fault leaves the fault's line, and the
    daemon's drain logs the count of the rest."""
    import logging

    from ufmd.daemon import _drain_events
    from ufmd.loop import LoopEvents
    from ufmd.pid import PidGains

    system = sim_system()
    loop = system.loop
    loop.events = LoopEvents(capacity=8)
    loop.inbox.put(SetGains(PidGains(1.0, 0.0, 0.0)))
    loop.apply_inbox()
    loop._fault("test: hub angle stuck")
    for k in range(20):
        loop.inbox.put(SetGains(PidGains(1.0 + k, 0.0, 0.0)))
    loop.apply_inbox()
    assert loop.events.dropped == 22 - 8
    with caplog.at_level(logging.INFO, logger="ufmd"):
        _drain_events(loop)
    lines = [r.getMessage() for r in caplog.records]
    assert any("fault: test: hub angle stuck" in line for line in lines)
    assert sum("command: gains" in line for line in lines) == 7
    assert any(r.levelno == logging.WARNING and r.getMessage().startswith("14 loop event(s) not logged")
               for r in caplog.records)
    caplog.clear()
    loop.inbox.put(SetGains(PidGains(2.0, 0.0, 0.0)))
    loop.apply_inbox()
    with caplog.at_level(logging.INFO, logger="ufmd"):
        _drain_events(loop)
    assert [r.getMessage() for r in caplog.records] == [f"cycle {loop.cycle_index}: command: gains PidGains(kp=2.0, ki=0.0, kd=0.0)"]
