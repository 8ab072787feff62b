"""End to end: every fault injected between the daemon and an emulated device ends in a latched
fault that says what failed, with the output safe in the cycle that detects it: the loop's
output is the safe value in that cycle, and the device's output goes safe with no further
cycle run (by the host's SAFE frame, or by the device's watchdog when the link is gone).

A lost or damaged frame is a miss: once, it is counted and the run goes on; every cycle, it is a
fault once the miss budget ([safety] max_miss_gap_s) is spent. A link that is gone or an
encoder that sticks latches by itself.
"""

from __future__ import annotations

import contextlib

import pytest

from conditions import wait_until
from e2e import emulated_device
from ufmd.daemon import build_system
from hal_sim.link_faults import ALL
from ufmd.safety import SafetyConfig, State

RUN_IN_CYCLES = 105  # just after the first +0.3 rad step of the bang-bang reference (at 1 s): driven hard
BUDGET = round(SafetyConfig().max_miss_gap_s / 0.01)  # lost samples in a row that are a fault, at 100 Hz
#: Cycles until one miss every other cycle exceeds the window's share (25 % of 100 cycles at 100 Hz).
WINDOW_BUDGET_ALTERNATE = 2 * (int(SafetyConfig().max_miss_fraction * SafetyConfig().miss_window_s / 0.01) + 1)
#: Deadlines far above this machine's worst stalls, so that only the injected faults fault.
LINK = {"exchange_timeout_s": 0.5, "watchdog_s": 1.0}

FAULTS = {  # name: (inject, what the latched fault's reason says, cycles to detect at most)
    "dropped reply": (lambda d: d.faults.drop_replies(), "HalTimeout", BUDGET),
    "delayed reply": (lambda d: d.faults.delay_replies(1.0), "HalTimeout", BUDGET),
    "corrupted reply": (lambda d: d.faults.corrupt_replies(ALL), "HalCorruptFrame", BUDGET),
    # Every output frame lost: every other read reports the gap, so the window's share trips it.
    "dropped command": (lambda d: d.faults.drop_commands(ALL), "SequenceGap", WINDOW_BUDGET_ALTERNATE),
    "disconnection": (lambda d: d.faults.disconnect(), "HalDisconnected", 2),
    "stuck encoder": (lambda d: d.daq.rig.faults.stuck_encoder(), "encoder stuck", round(SafetyConfig().stuck_s / 0.01) + 1),
}
CAN_FAULTS = {
    "bus error": (lambda d: d.faults.bus_error(), "BusError", BUDGET),
    "bus-off": (lambda d: d.faults.bus_off(), "BusOff", 2),
}
ONCE = {  # a single lost or damaged frame: counted, never a fault
    "dropped reply": lambda d: d.faults.drop_replies(1),
    "corrupted reply": lambda d: d.faults.corrupt_replies(1),
    "dropped command": lambda d: d.faults.drop_commands(1),
}
CAN_ONCE = {"bus error": lambda d: d.faults.bus_error()}
CASES = [("serial", name) for name in FAULTS] + [("can", name) for name in {**FAULTS, **CAN_FAULTS}]
ONCE_CASES = [("serial", name) for name in ONCE] + [("can", name) for name in {**ONCE, **CAN_ONCE}]


@contextlib.contextmanager
def driving(link: str):
    """The daemon's loop on the emulated device, armed, running and driving the motor hard."""
    device_cm, config_for = emulated_device(link, LINK)
    with device_cm as device:
        system = build_system(config_for(device), virtual_time=True)
        system.hal.open()
        try:
            system.loop.arm_and_start()
            for _ in range(RUN_IN_CYCLES):
                system.loop.cycle()
            assert system.loop.supervisor.state is State.RUNNING, system.loop.supervisor.fault_reason
            assert abs(system.loop.last_u) >= 1.0
            wait_until(lambda: not device.daq.output_is_safe, 2.0, "the device drives the motor")
            yield device, system
        finally:
            system.hal.close()


@pytest.mark.parametrize("link, fault", CASES, ids=[f"{link}-{fault}" for link, fault in CASES])
def test_a_fault_latches_with_its_reason_and_the_output_safe_in_the_detecting_cycle(link, fault):
    inject, reason, within = {**FAULTS, **CAN_FAULTS}[fault]
    with driving(link) as (device, system):
        loop, hal = system.loop, system.hal
        for cycles in range(1, within + 1):
            inject(device)  # every cycle: the fault persists
            loop.cycle()
            if loop.supervisor.state is State.FAULT:
                break
        assert loop.supervisor.state is State.FAULT, f"{fault} not detected within {within} cycles"
        assert reason in loop.supervisor.fault_reason
        detecting = loop.telemetry.since(loop.telemetry.seq - 1)
        assert detecting["state"][0] == State.FAULT and detecting["u_volts"][0] == hal.info.safe_volts

        # No further cycle runs: the device's output goes safe from what that cycle did.
        wait_until(lambda: device.daq.output_is_safe, 2.0, "the device's output is safe")
        assert device.daq.applied_volts == 0.0
        if fault == "disconnection":
            assert device.daq.watchdog_trips == 1  # with the link gone, the watchdog did it
        elif within not in (BUDGET, WINDOW_BUDGET_ALTERNATE):  # (a miss budget takes seconds here: the 1 s watchdog may go first)
            assert device.daq.watchdog_trips == 0


@pytest.mark.parametrize("link, fault", ONCE_CASES, ids=[f"{link}-{fault}" for link, fault in ONCE_CASES])
def test_a_single_lost_or_damaged_frame_is_counted_and_the_run_goes_on(link, fault):
    inject = {**ONCE, **CAN_ONCE}[fault]
    with driving(link) as (device, system):
        loop = system.loop
        inject(device)
        for _ in range(50):
            loop.cycle()
        assert loop.supervisor.state is State.RUNNING, loop.supervisor.fault_reason
        assert loop.supervisor.misses == 1
        assert not device.daq.output_is_safe
