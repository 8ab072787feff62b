"""The serial and CAN drivers against their emulated devices: handshake, scaling and wrap-around,
deadlines, and a HalError that says what failed for every fault a link can show."""

from __future__ import annotations

import math
import os
import time

import pytest

from conditions import wait_until
from drivers.daq import DaqConfig, facts_problems
from drivers.errors import BusError, BusOff, DeviceMismatch, SequenceGap, WatchdogTripped
from drivers.serial_daq import SerialDaq
from hal_factories import EXCHANGE_TIMEOUT_S, LINKS, PERIOD_S, can_config, driven, opened, serial_config
from hal_sim.daq_device import DeviceConfig
from hal_sim.simhal import SimRigConfig
from ufmd.hal import STATUS_DEVICE_SAFE, DeviceRanges, HalCorruptFrame, HalDisconnected, HalTimeout
from ufmd.protocol.messages import HelloReply

LOCKSTEP = DeviceConfig(clock="lockstep")
#: The drivers sample on the device's clock: the cycle time a read is given is not used.
CYCLE_T_S = 0.0


@pytest.fixture(params=sorted(LINKS))
def link(request):
    return LINKS[request.param]


def test_the_handshake_gives_the_devices_facts_and_a_safe_start(link):
    with opened(link) as (device, hal):
        assert hal.device_facts == device.daq.facts
        sample = hal.read(CYCLE_T_S)
        assert sample.status & STATUS_DEVICE_SAFE and sample.hub_angle_rad == 0.0
        assert hal.read(CYCLE_T_S).t_s == pytest.approx(sample.t_s + PERIOD_S)  # the device's clock, one model sample on


def test_a_device_other_than_the_configured_one_is_refused_and_released(link):
    other = DeviceConfig(rig=SimRigConfig(encoder_counts_per_rev=4096, dac_bits=10), clock="lockstep")
    with driven(link, other) as (device, hal):
        with pytest.raises(DeviceMismatch) as caught:
            hal.open()
        assert "encoder_counts_per_rev: the device reports 4096, the configuration says 8192" in str(caught.value)
        assert "dac_bits: the device reports 10, the configuration says 12" in str(caught.value)
        ranges = DeviceRanges(encoder_counts_per_rev=4096, dac_bits=10)
        matching = link.driver(link.config(device, ranges=ranges), period_s=PERIOD_S)
        matching.open()  # the refused driver let go of the port
        matching.close()


def test_a_device_of_another_protocol_version_or_watchdog_is_refused():
    facts = DeviceConfig().facts()
    config = DaqConfig()
    assert facts_problems(config, HelloReply(1, 100, facts, 0, 0), 100) == []
    assert facts_problems(config, HelloReply(2, 100, facts, 0, 0), 100) == [
        "the device speaks protocol version 2, this driver 1"
    ]
    assert facts_problems(config, HelloReply(1, 500, facts, 0, 0), 100) == [
        "the device armed a 500 ms watchdog, 100 ms were asked for"
    ]


def test_no_device_means_a_handshake_timeout(link):
    if link.driver is SerialDaq:
        master, slave = os.openpty()  # a port with nothing behind it
        config = serial_config(os.ttyname(slave), open_timeout_s=0.2)
    else:
        master = slave = -1
        config = can_config("ufmd-test-nobody", open_timeout_s=0.2)
    try:
        hal = link.driver(config, period_s=PERIOD_S)
        with pytest.raises(HalTimeout, match="no handshake reply within 0.2 s"):
            hal.open()
        hal.safe()  # still never raises
    finally:
        for fd in (master, slave):
            if fd >= 0:
                os.close(fd)


def test_the_serial_port_is_exclusive():
    link = LINKS["serial"]
    with opened(link) as (device, _):
        second = SerialDaq(serial_config(device.port), period_s=PERIOD_S)
        with pytest.raises(HalDisconnected, match="cannot open the port.*exclusively lock"):
            second.open()


@pytest.mark.parametrize("start_count, volts", [(65530, 2.0), (5, -2.0)])
def test_the_encoder_unwraps_across_its_counters_end(link, start_count, volts):
    config = DeviceConfig(clock="lockstep", encoder_bits=16, encoder_start_count=start_count)
    with opened(link, config) as (device, hal):
        resolution = hal.info.encoder_resolution_rad
        hal.read(CYCLE_T_S)
        for _ in range(60):
            hal.write(volts)
            angle = hal.read(CYCLE_T_S).hub_angle_rad
            assert abs(angle - device.daq.rig.hub_angle_rad) <= resolution  # one count of quantisation
        assert math.copysign(1.0, angle) == math.copysign(1.0, volts)
        assert abs(angle) > 10 * resolution  # far past the counter's end


def test_a_read_never_waits_beyond_its_deadline(link):
    with opened(link, LOCKSTEP) as (device, hal):
        device.faults.drop_replies()
        started = time.monotonic()
        with pytest.raises(HalTimeout, match=r"no sample for read 1 within 500 ms"):
            hal.read(CYCLE_T_S)
        waited = time.monotonic() - started
        assert EXCHANGE_TIMEOUT_S <= waited < EXCHANGE_TIMEOUT_S + 1.0


def test_a_late_reply_times_out_and_is_not_taken_for_the_next_one(link):
    with opened(link, LOCKSTEP) as (device, hal):
        hal.read(CYCLE_T_S)
        device.faults.delay_replies(2 * EXCHANGE_TIMEOUT_S)
        with pytest.raises(HalTimeout):
            hal.read(CYCLE_T_S)
        device.faults.clear()
        wait_until(lambda: not device.delayed_replies, 2.0, "the late reply has left the device")
        assert hal.late_samples == 0
        hal.read(CYCLE_T_S)  # the late reply to read 2 is skipped; read 3's answer is taken
        assert hal.late_samples == 1  # and counted: the device was alive, the answer late


def test_a_lost_reply_is_not_counted_as_a_late_one(link):
    with opened(link, LOCKSTEP) as (device, hal):
        device.faults.drop_replies(1)
        with pytest.raises(HalTimeout):
            hal.read(CYCLE_T_S)
        hal.read(CYCLE_T_S)
        assert hal.late_samples == 0


def test_a_corrupt_reply_is_a_corrupt_frame(link):
    with opened(link, LOCKSTEP) as (device, hal):
        device.faults.corrupt_replies(1)
        with pytest.raises(HalCorruptFrame, match="CRC mismatch|FEEDBACK_B: 6 data bytes, expected 7"):
            hal.read(CYCLE_T_S)
        hal.read(CYCLE_T_S)  # one damaged frame; the link carries on


def test_a_lost_output_frame_is_a_sequence_gap(link):
    with opened(link, LOCKSTEP) as (device, hal):
        hal.read(CYCLE_T_S)
        device.faults.drop_commands(1)
        hal.write(1.0)
        with pytest.raises(SequenceGap, match="applied output frame 0 last, the host sent 1: an output frame was lost"):
            hal.read(CYCLE_T_S)


def test_a_disconnection_is_reported_as_such(link):
    with opened(link, LOCKSTEP) as (device, hal):
        hal.read(CYCLE_T_S)
        device.faults.disconnect()
        wait_until(lambda: device.left, 2.0, "the device has left")
        with pytest.raises(HalDisconnected, match="hung up|read failed|write failed|no node acknowledged"):
            hal.read(CYCLE_T_S)


def test_a_frame_the_device_rejects_is_reported_by_it():
    """Line noise towards the device: it drops the frame and says so in its next sample."""
    with opened(LINKS["serial"], LOCKSTEP) as (device, hal):
        noise = os.open(device.port, os.O_WRONLY | os.O_NOCTTY)  # beside the driver's (advisory) lock
        try:
            os.write(noise, b"\x05\x11\x22\x33\x44\x00")
        finally:
            os.close(noise)
        wait_until(lambda: device.daq.rejected_frames == 1, 2.0, "the device rejected the noise")
        with pytest.raises(HalCorruptFrame, match="the device rejected a damaged or unknown frame"):
            hal.read(CYCLE_T_S)


@pytest.mark.parametrize("event, error, text", [("bus_off", BusOff, "bus-off"), ("bus_error", BusError, "protocol violation")])
def test_can_bus_errors_and_bus_off_end_the_exchange(event, error, text):
    with opened(LINKS["can"], LOCKSTEP) as (device, hal):
        hal.read(CYCLE_T_S)
        getattr(device.faults, event)()
        with pytest.raises(error, match=text):
            hal.read(CYCLE_T_S)


def test_the_device_watchdog_makes_the_output_safe_and_the_host_hears_of_it(link):
    """The host falls silent after a command, as a killed daemon does (the SIGKILL test in
    test_device_watchdog.py does it to a daemon process; python-can's virtual bus cannot reach
    across processes, so for CAN this is that test)."""
    with opened(link, LOCKSTEP, watchdog_s=0.2) as (device, hal):
        hal.read(CYCLE_T_S)
        hal.write(3.0)
        wait_until(lambda: device.daq.watchdog_trips == 1, 5.0, "the watchdog tripped")
        assert device.daq.commands == 1  # it tripped while driving: a trip happens only then
        assert device.daq.output_is_safe and device.daq.applied_volts == 0.0
        with pytest.raises(WatchdogTripped, match="no output frame within 200 ms"):
            hal.read(CYCLE_T_S)


def test_close_leaves_the_device_output_safe(link):
    with driven(link, LOCKSTEP) as (device, hal):
        hal.open()
        hal.read(CYCLE_T_S)
        hal.write(3.0)
        wait_until(lambda: not device.daq.output_is_safe, 2.0, "the device drives its output")
        hal.close()
        wait_until(lambda: device.daq.output_is_safe, 2.0, "the device's output is safe after close()")
        assert device.daq.watchdog_trips == 0  # made safe by the host, not by the watchdog
