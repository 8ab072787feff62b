"""Every injected fault drives the output safe in the cycle it is detected, and latches."""

from __future__ import annotations

import dataclasses
import math

import pytest

from hal_sim.simhal import SimHal, SimRigConfig
from rig import run_cycles, sim_system
from ufmd.config import LoopConfig
from ufmd.inbox import Arm, Reset, Start
from ufmd.loop import VirtualClock
from ufmd.reference import ReferenceConfig
from ufmd.safety import SafetyConfig, State


def assert_faulted_this_cycle(system, match: str) -> None:
    loop, hal = system.loop, system.hal
    assert loop.supervisor.state is State.FAULT
    assert match in loop.supervisor.fault_reason
    assert hal.output_is_safe and hal.applied_volts == hal.info.safe_volts
    last = loop.telemetry.since(loop.telemetry.seq - 2)
    # The cycle before drove the motor; the detecting cycle recorded FAULT and the safe output.
    assert last["state"][0] == State.RUNNING and last["u_volts"][0] != 0.0
    assert last["state"][1] == State.FAULT and last["u_volts"][1] == 0.0


def run_until_fault(system, limit: int) -> int:
    for n in range(1, limit + 1):
        system.loop.cycle()
        if system.loop.supervisor.state is State.FAULT:
            return n
    raise AssertionError(f"no fault within {limit} cycles")


@pytest.mark.parametrize(
    "inject, match",
    [
        (lambda f: f.dac_write_failure(), "HAL write failed: HalWriteError"),
        (lambda f: f.encoder_jump(0.5), "hub angle jumped"),
        (lambda f: f.accel_non_finite(), "tip acceleration not finite"),
        (lambda f: f.accel_saturated(), "accelerometer saturated"),
    ],
)
def test_each_fault_is_caught_in_the_cycle_it_appears(inject, match):
    system = sim_system()
    run_cycles(system.loop, 150)  # well into the first step: the motor is driven
    inject(system.hal.faults)
    system.loop.cycle()
    assert_faulted_this_cycle(system, match)


def test_an_encoder_fault_the_device_reports_is_a_fault():
    from ufmd.hal import STATUS_ENCODER_FAULT, Sample

    system = sim_system()
    run_cycles(system.loop, 150)
    read = system.hal.read

    def flagged(cycle_t_s: float) -> Sample:
        s = read(cycle_t_s)
        return Sample(s.t_s, s.hub_angle_rad, s.tip_accel_mps2, s.status | STATUS_ENCODER_FAULT)

    system.hal.read = flagged
    system.loop.cycle()
    assert_faulted_this_cycle(system, "the device reports an encoder fault")


def test_a_stuck_encoder_is_caught_after_the_configured_cycles():
    system = sim_system(safety=SafetyConfig(stuck_s=0.1, stuck_min_volts=0.5))
    run_cycles(system.loop, 101)  # the reference has just stepped: the output is large
    system.hal.faults.stuck_encoder()
    cycles = run_until_fault(system, 50)
    assert cycles == 10  # ten readings equal to the last good one
    assert_faulted_this_cycle(system, "encoder stuck")


@pytest.mark.parametrize("period_s", [0.01, 0.001])
def test_a_stuck_encoder_latches_after_stuck_s_whatever_the_period_before_the_arm_leaves_its_limits(period_s):
    """Counted in cycles (100), it took 1 s at 100 Hz, and the arm, driven blind meanwhile, ran
    on to 3.1 rad, twice its limits, which a stuck encoder hides from the limit check."""
    system = sim_system(loop=LoopConfig(period_s=period_s))
    run_cycles(system.loop, round(1.05 / period_s))  # the reference has just stepped: the output is large
    system.hal.faults.stuck_encoder()
    assert run_until_fault(system, 1000) == round(SafetyConfig().stuck_s / period_s)
    assert "encoder stuck" in system.loop.supervisor.fault_reason
    assert abs(system.hal.hub_angle_rad) < 0.5 * SafetyConfig().hub_angle_max_rad


def test_leaving_the_angle_limits_is_a_fault():
    system = sim_system(safety=SafetyConfig(hub_angle_min_rad=-0.2, hub_angle_max_rad=0.2, reference_margin_rad=0.0))
    run_until_fault(system, 500)
    assert_faulted_this_cycle(system, "outside [-0.2, 0.2] rad")


def test_a_stale_sample_is_a_fault():
    system = sim_system()
    run_cycles(system.loop, 120)
    read = system.hal.read
    system.hal.read = lambda cycle_t_s: read(1.19)  # the device's clock stops: the same sample again
    assert run_until_fault(system, 10) == 3  # three repeats of the last sample
    assert_faulted_this_cycle(system, "sample stale")


def test_consecutive_overruns_beyond_the_budget_are_a_fault():
    system = sim_system(safety=SafetyConfig(max_consecutive_overruns=3))
    clock = VirtualClock()
    read = system.hal.read

    def slow_read(cycle_t_s):
        if system.loop.cycle_index > 120:
            clock.advance(system.loop.period_ns * 3 // 2)  # each cycle takes 1.5 periods
        return read(cycle_t_s)

    system.hal.read = slow_read
    system.loop.run(clock, should_stop=lambda: system.loop.supervisor.state is State.FAULT, max_cycles=400)
    assert system.loop.supervisor.state is State.FAULT
    assert "3 consecutive overruns" in system.loop.supervisor.fault_reason
    assert system.hal.output_is_safe


def test_a_fault_stays_latched_until_reset_even_when_its_cause_is_gone():
    system = sim_system()
    run_cycles(system.loop, 150)
    system.hal.faults.dac_write_failure()
    system.loop.cycle()
    system.hal.faults.clear()
    run_cycles(system.loop, 50)
    assert system.loop.supervisor.state is State.FAULT
    assert system.hal.output_is_safe
    refused = system.loop.inbox.put(Arm())
    system.loop.cycle()
    assert not refused.ok and "FAULT" in refused.detail and "HalWriteError" in refused.detail
    for command in (Reset(), Arm(), Start()):
        reply = system.loop.inbox.put(command)
        system.loop.cycle()
        assert reply.ok, reply.detail
    run_cycles(system.loop, 5)
    assert system.loop.supervisor.state is State.RUNNING
    assert not system.hal.output_is_safe


def test_idle_and_armed_hold_the_output_safe():
    system = sim_system(running=False)
    run_cycles(system.loop, 20)
    assert system.loop.supervisor.state is State.IDLE and system.hal.output_is_safe
    system.loop.inbox.put(Arm())
    run_cycles(system.loop, 20)
    assert system.loop.supervisor.state is State.ARMED and system.hal.output_is_safe
    assert system.hal.writes == 0


def test_a_clean_run_never_faults():
    system = sim_system(reference=ReferenceConfig(kind="square", amplitude_rad=0.3, period_s=4.0))
    run_cycles(system.loop, 3000)
    assert system.loop.supervisor.state is State.RUNNING, system.loop.supervisor.fault_reason


def test_the_sim_refuses_a_model_at_the_wrong_rate_unless_told_to_resample():
    with pytest.raises(ValueError, match=r"Ts = 0.01 s but the loop period is 0.005 s"):
        SimHal(SimRigConfig(resample=False), period_s=0.005)
    hal = SimHal(SimRigConfig(resample=True), period_s=0.005)
    assert hal.model.ts_s == 0.005


def test_sim_dac_quantises_and_zero_is_exact():
    hal = SimHal(SimRigConfig(), period_s=0.01)
    hal.open()
    hal.write(0.0)
    assert hal.applied_volts == 0.0
    hal.write(1.2345)
    assert abs(hal.applied_volts - 1.2345) <= hal.info.dac_resolution_volts / 2
    hal.write(10.0)
    assert hal.applied_volts == pytest.approx(10.0 - hal.info.dac_resolution_volts)


def test_sim_encoder_is_quantised_to_counts():
    hal = SimHal(SimRigConfig(encoder_counts_per_rev=1000), period_s=0.01)
    hal.open()
    hal.read(0.0)
    for k in range(1, 31):
        hal.write(3.0)
        angle = hal.read(k * 0.01).hub_angle_rad
    counts = angle / (2 * math.pi / 1000)
    assert counts == pytest.approx(round(counts), abs=1e-9)


def test_sim_noise_is_seeded():
    def accel_trace(seed):
        hal = SimHal(dataclasses.replace(SimRigConfig(), seed=seed), period_s=0.01)
        hal.open()
        return [hal.read(k * 0.01).tip_accel_mps2 for k in range(20)]

    assert accel_trace(1) == accel_trace(1)
    assert accel_trace(1) != accel_trace(2)


def test_the_tip_accelerometer_rings_at_the_flexible_mode():
    """After a hub step, the tip acceleration oscillates at the configured natural frequency."""
    import numpy as np

    from hal_sim.flex import FlexConfig, FlexibleMode

    ts = 0.001
    flex = FlexibleMode(FlexConfig(natural_frequency_hz=2.0, damping_ratio=0.02), ts)
    theta = np.r_[np.zeros(10), np.full(5000, 0.1)]
    accel = np.array([flex.step(x) for x in theta])[100:]
    crossings = np.flatnonzero(np.diff(np.sign(accel)) != 0)
    period_s = 2 * np.mean(np.diff(crossings)) * ts
    damped_hz = 2.0 * math.sqrt(1 - 0.02**2)
    assert 1 / period_s == pytest.approx(damped_hz, rel=0.01)
