"""Time and budgets: a slow host is counted, never read as a broken sensor; a lost sample is a
miss, handled by its policy for one cycle and a fault only past its budget; what is really
broken still latches, and the daemon's loop goes on in FAULT with the output safe."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from hal_sim.faults import FAULT_KINDS, FaultInjector, ScheduledFault
from rig import run_cycles, sim_system
from ufmd.config import LoopConfig
from ufmd.hal import HalDisconnected
from ufmd.inbox import Reset, SetReference
from ufmd.loop import VirtualClock
from ufmd.reference import step
from ufmd.safety import SafetyConfig, State

KHZ = LoopConfig(period_s=0.001)


def last(system, n: int) -> dict:
    ring = system.loop.telemetry
    return ring.since(ring.seq - n)


def test_one_lost_sample_holds_the_output_for_that_cycle_and_is_counted():
    system = sim_system()
    run_cycles(system.loop, 150)
    system.hal.faults.read_timeout()
    system.loop.cycle()
    system.hal.faults.clear()
    run_cycles(system.loop, 5)
    loop = system.loop
    assert loop.supervisor.state is State.RUNNING
    assert loop.supervisor.misses == 1
    cycles = last(system, 7)
    assert list(cycles["missed"]) == [0, 1, 0, 0, 0, 0, 0]
    assert cycles["u_volts"][1] == cycles["u_volts"][0] != 0.0  # held, not safe
    assert np.isnan(cycles["y_rad"][1])


def test_with_the_safe_policy_a_lost_sample_makes_that_cycle_safe():
    system = sim_system(safety=SafetyConfig(miss_policy="safe"))
    run_cycles(system.loop, 150)
    system.hal.faults.read_timeout()
    system.loop.cycle()
    assert system.hal.output_is_safe
    system.hal.faults.clear()
    system.loop.cycle()
    assert system.loop.supervisor.state is State.RUNNING and not system.hal.output_is_safe


def cycles_of_timeouts_until_a_fault(system, most: int) -> int | None:
    """After 150 good cycles, every read times out: the cycle (counted from 1) that faults."""
    run_cycles(system.loop, 150)
    system.hal.faults.read_timeout()
    for n in range(1, most + 1):
        system.loop.cycle()
        if system.loop.supervisor.state is State.FAULT:
            return n
    return None

def test_lost_samples_in_a_row_beyond_the_budget_are_a_fault_in_the_stated_cycle():
    system = sim_system(safety=SafetyConfig(max_miss_gap_s=0.04))  # 4 cycles of 10 ms
    assert cycles_of_timeouts_until_a_fault(system, 10) == 4
    reason = system.loop.supervisor.fault_reason
    assert "4 cycles in a row without a sample (budget 0.04 s: 4 cycles)" in reason and "HalTimeout" in reason
    assert system.hal.output_is_safe and last(system, 1)["u_volts"][0] == 0.0


def test_too_large_a_share_of_lost_samples_in_a_window_is_a_fault():
    system = sim_system(safety=SafetyConfig(miss_window_s=1.0, max_miss_fraction=0.1))  # 10 of 100 cycles
    loop, faults = system.loop, system.hal.faults
    run_cycles(loop, 100)  # one whole window, clean
    for n in range(1, 100):
        if n % 3 == 0:
            faults.read_timeout()
        loop.cycle()
        faults.clear()
        if loop.supervisor.state is State.FAULT:
            break
    assert loop.supervisor.state is State.FAULT
    assert n == 33  # the 11th miss of the window
    assert "11 of the last 33 cycles without a sample" in loop.supervisor.fault_reason


def every_third_read_times_out(system, cycles: int, answered_late: bool) -> int | None:
    """After a clean window, every third read times out (its sample then counted as answered
    late, as a DAQ driver counts an answer that came after the deadline, or not): the cycle
    (counted from 1) that faults."""
    loop, hal = system.loop, system.hal
    run_cycles(loop, 100)
    for n in range(1, cycles + 1):
        if n % 3 == 0:
            hal.faults.read_timeout()
        loop.cycle()
        if n % 3 == 0:
            hal.faults.clear()
            if answered_late:
                hal.late_samples += 1  # the late answer, which the next read skips
        if loop.supervisor.state is State.FAULT:
            return n
    return None


def test_misses_answered_late_are_counted_but_not_held_against_the_share_of_lost_samples():
    budget = SafetyConfig(miss_window_s=1.0, max_miss_fraction=0.1)  # 10 of 100 cycles
    assert every_third_read_times_out(sim_system(safety=budget), 600, answered_late=False) == 33
    system = sim_system(safety=budget)
    assert every_third_read_times_out(system, 600, answered_late=True) is None
    system.loop.cycle()  # the read that takes the last late answer
    supervisor = system.loop.supervisor
    assert supervisor.state is State.RUNNING
    assert supervisor.misses == 200 and supervisor.late_samples == 200


def test_misses_answered_late_still_fault_past_the_gap_budget():
    system = sim_system(safety=SafetyConfig(max_miss_gap_s=0.04))  # 4 cycles of 10 ms
    loop, hal = system.loop, system.hal
    run_cycles(loop, 150)
    hal.faults.read_timeout()
    for n in range(1, 11):
        loop.cycle()
        hal.late_samples += 1  # every one answered, too late
        if loop.supervisor.state is State.FAULT:
            break
    assert n == 4 and "4 cycles in a row without a sample" in loop.supervisor.fault_reason
    assert hal.output_is_safe


def stall_at(system, clock: VirtualClock, cycle: int, seconds: float) -> None:
    """Make the read of `cycle` take `seconds`, so that the next wake comes that late."""
    read = system.hal.read
    done = []

    def stalling_read(cycle_t_s):
        if system.loop.cycle_index == cycle and not done:
            done.append(True)
            clock.advance(round(seconds * 1e9))
        return read(cycle_t_s)

    system.hal.read = stalling_read


@pytest.mark.parametrize("stall_s", [0.02, 0.05, 0.08])
def test_a_stalled_host_is_counted_not_read_as_a_jumping_encoder(stall_s):
    """At 1 kHz, in the middle of the first step (the hub turning at about 1 rad/s), the loop
    is held off for 20 to 80 ms: the hub moves on meanwhile, and nothing faults."""
    system = sim_system(loop=KHZ)
    clock = VirtualClock()
    stall_at(system, clock, 1030, stall_s)
    system.loop.run(clock, lambda: False, max_cycles=1500)
    loop = system.loop
    assert loop.supervisor.state is State.RUNNING, loop.supervisor.fault_reason
    assert loop.supervisor.late_wakes == 1
    assert loop.stats.missed_periods == round(stall_s / 0.001) - 1
    t = loop.telemetry.since(0)
    moved = np.abs(np.diff(t["y_rad"])).max()
    assert moved > 20 * 0.001 * 0.5  # the hub did move across the gap: the old one-period limit would have tripped


def output_jump_across_a_stall(resync: bool) -> float:
    system = sim_system(loop=KHZ)
    if not resync:
        system.loop.pid.resync = lambda: None
    clock = VirtualClock()
    stall_at(system, clock, 1030, 0.08)
    system.loop.run(clock, lambda: False, max_cycles=1200)
    t = system.loop.telemetry.since(0)
    gap = int(np.argmax(np.diff(t["t_s"]))) + 1  # the first cycle after the stall
    return abs(t["u_volts"][gap] - t["u_volts"][gap - 1])


def test_no_derivative_kick_after_a_stall():
    """The derivative starts afresh after the gap: without that, the 80 ms of motion would be
    differenced as if one period had passed (a kick of volts)."""
    assert output_jump_across_a_stall(resync=True) < 0.6
    assert output_jump_across_a_stall(resync=False) > 2.0


def test_a_stall_longer_than_the_budget_while_running_is_a_fault():
    system = sim_system(loop=KHZ, safety=SafetyConfig(max_late_s=0.1))
    clock = VirtualClock()
    stall_at(system, clock, 1030, 0.25)
    system.loop.run(clock, lambda: system.loop.supervisor.state is State.FAULT, max_cycles=1500)
    assert system.loop.supervisor.state is State.FAULT
    assert re.search(r"woke 2[45]\d ms late: no control for longer than 100 ms", system.loop.supervisor.fault_reason)
    assert system.hal.output_is_safe


def test_a_real_jump_after_a_stall_still_latches_in_its_cycle():
    system = sim_system(loop=KHZ)
    clock = VirtualClock()
    stall_at(system, clock, 1030, 0.05)
    read = system.hal.read

    def jump_after_the_stall(cycle_t_s):
        if system.loop.cycle_index == 1080:  # the first cycle after the stall: 50 ms have passed
            system.hal.faults.encoder_jump(1.2)  # more than 20 rad/s for 50 ms allows
        return read(cycle_t_s)

    system.hal.read = jump_after_the_stall
    system.loop.run(clock, lambda: system.loop.supervisor.state is State.FAULT, max_cycles=1500)
    assert "hub angle jumped" in system.loop.supervisor.fault_reason
    assert system.loop.cycle_index == 1081


def test_a_gone_device_latches_at_once_and_is_left_alone_until_reconnected():
    system = sim_system()
    loop = system.loop
    run_cycles(loop, 150)
    calls = []
    system.hal.read = lambda cycle_t_s: calls.append("read") or (_ for _ in ()).throw(HalDisconnected("sim: unplugged"))
    loop.cycle()
    assert loop.supervisor.state is State.FAULT and "HalDisconnected: sim: unplugged" in loop.supervisor.fault_reason
    assert loop.hal_lost and system.hal.output_is_safe
    run_cycles(loop, 20)
    assert calls == ["read"]  # not touched again
    reply = loop.inbox.put(Reset())
    loop.cycle()
    assert not reply.ok and "disconnected" in reply.detail
    assert loop.telemetry.since(loop.telemetry.seq - 1)["missed"][0] == 1


def test_in_fault_the_loop_goes_on_with_the_output_safe_and_records_every_cycle():
    system = sim_system()
    loop = system.loop
    run_cycles(loop, 150)
    system.hal.faults.dac_write_failure()
    run_cycles(loop, 1)
    system.hal.faults.clear()
    seq = loop.telemetry.seq
    run_cycles(loop, 300)
    after = loop.telemetry.since(seq)
    assert len(after["seq"]) == 300 and set(after["state"]) == {State.FAULT}
    assert set(after["u_volts"]) == {0.0} and np.isfinite(after["y_rad"]).all()  # the arm is still watched
    assert system.hal.output_is_safe and loop.supervisor.fault_count == 1


def test_a_reference_beyond_the_limits_is_refused_with_the_reason():
    system = sim_system()
    loop = system.loop
    run_cycles(loop, 50)
    reply = loop.inbox.put(SetReference(step(5.0)))
    loop.cycle()
    assert not reply.ok and "spans [0, 5] rad, outside [-1.3, 1.3] rad" in reply.detail
    assert loop.reference.name == "bang-bang" and loop.supervisor.state is State.RUNNING


def test_transitions_reach_the_hook_before_the_sample_reaches_the_ring():
    system = sim_system()
    loop = system.loop
    seen = []
    loop.on_transition = lambda state, reason, cycle: seen.append((state, reason, cycle, loop.telemetry.seq))
    run_cycles(loop, 150)
    system.hal.faults.dac_write_failure()
    loop.cycle()
    (state, reason, cycle, seq_then), = seen
    assert state is State.FAULT and "HalWriteError" in reason
    assert seq_then == loop.telemetry.seq - 1  # the detecting cycle's sample came after the hook


def test_sim_keeps_still_while_idle_however_long():
    """The study's disturbance belongs to a run: a rig left IDLE does not drift into its limits."""
    system = sim_system(running=False)
    run_cycles(system.loop, 6000)  # a minute at 100 Hz, past the disturbance's 17 s
    assert system.loop.supervisor.state is State.IDLE
    assert abs(system.hal.hub_angle_rad) < 1e-9


def test_faults_scheduled_in_the_configuration_happen_on_the_rigs_clock():
    from ufmd.config import backend_config, parse

    config = parse(
        '[daemon]\nautostart = true\n'
        '[[sim.faults]]\nkind = "read-timeout"\nat_s = 2.0\nduration_s = 0.03\n'
        '[[sim.faults]]\nkind = "encoder-jump"\nat_s = 4.0\nrad = 0.5\n',
        "<test>",
    )
    assert [f.kind for f in backend_config(config).faults] == ["read-timeout", "encoder-jump"]
    from ufmd.daemon import build_system

    system = build_system(config, virtual_time=True)
    system.hal.open()
    system.loop.arm_and_start()
    loop = system.loop
    loop.run(VirtualClock(), lambda: loop.supervisor.state is State.FAULT, max_cycles=1000)
    assert loop.supervisor.misses == 3  # 30 ms without a sample at 100 Hz: counted, no fault
    assert "hub angle jumped +0.5" in loop.supervisor.fault_reason
    assert abs(loop.timebase.now_s - 4.0) < 0.011


@pytest.mark.parametrize("kind", [kind for kind in FAULT_KINDS if kind != "encoder-jump"])
def test_every_scheduled_kind_but_a_jump_switches_on_and_off_again(kind):
    faults = FaultInjector()
    fault = ScheduledFault(kind, at_s=1.0, duration_s=1.0)

    def switches() -> tuple:
        return tuple(getattr(faults, name) for name in FaultInjector.__slots__)

    clear = switches()
    faults.switch(fault, True)
    assert switches() != clear
    faults.switch(fault, False)
    assert switches() == clear


@pytest.mark.parametrize("kind, extent", [
    ("bang-bang", (-0.3, 0.3)), ("step", (0.0, 0.3)), ("square", (-0.3, 0.3)), ("sine", (-0.3, 0.3)), ("hold", (0.0, 0.0)),
])
def test_each_reference_says_how_far_it_goes(kind, extent):
    from ufmd.reference import ReferenceConfig

    assert ReferenceConfig(kind=kind).build().extent() == extent
    offset = ReferenceConfig(kind=kind, offset_rad=1.0, amplitude_rad=-0.2).build().extent()
    assert offset == {"bang-bang": (-0.2, 0.2), "step": (-0.2, 0.0), "hold": (1.0, 1.0)}.get(kind, (0.8, 1.2))


def test_a_bug_in_a_cycle_faults_the_loop_and_never_ends_it():
    system = sim_system()
    loop = system.loop
    run_cycles(loop, 150)

    class Broken:
        name = "broken"

        def value(self, t_s: float) -> float:
            raise ValueError("math domain error")

    loop.reference = Broken()
    loop.cycle()
    assert loop.supervisor.state is State.FAULT
    assert loop.supervisor.fault_reason == "internal error in the cycle: ValueError: math domain error"
    assert system.hal.output_is_safe and last(system, 1)["u_volts"][0] == 0.0
    run_cycles(loop, 10)  # and it goes on
    assert loop.telemetry.since(loop.telemetry.seq - 1)["state"][0] == State.FAULT


def test_a_control_thread_that_dies_is_an_error_not_a_clean_end(tmp_path, monkeypatch):
    import io
    import json

    from ufmd.config import Config, DaemonConfig
    from ufmd.bus_config import BusConfig
    from ufmd.daemon import RunOptions, run
    from ufmd.loop import ControlLoop

    def dies(self, *args, **kwargs):
        raise RuntimeError("a bug outside the cycle")

    monkeypatch.setattr(ControlLoop, "run", dies)
    config = dataclasses.replace(
        Config(), daemon=DaemonConfig(autostart=True, state_dir=str(tmp_path)), bus=BusConfig(enabled=False),
    )
    out = io.StringIO()
    assert run(config, RunOptions(duration_s=1.0), out) == 1
    assert "ERROR: the control loop failed: RuntimeError: a bug outside the cycle" in out.getvalue()
    assert "output safe (0 V, confirmed by the sim device)" in out.getvalue()
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["end"] == "with an error" and "a bug outside the cycle" in record["reason"]


@pytest.mark.parametrize("period_s", [0.01, 0.001])
def test_the_miss_budget_is_a_time_whatever_the_period(period_s):
    """Held as long as a host that stalls may be (max_late_s), no longer, at any rate."""
    system = sim_system(loop=dataclasses.replace(LoopConfig(), period_s=period_s))
    n = cycles_of_timeouts_until_a_fault(system, 1000)
    assert n == round(SafetyConfig().max_miss_gap_s / period_s)
    assert f"budget 0.2 s: {n} cycles" in system.loop.supervisor.fault_reason
