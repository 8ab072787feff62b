"""The rules of docs/serial-protocol.md and docs/can-protocol.md that a board written from them
alone found missing or ambiguous, each checked on the emulated device (the reference for a
device's behaviour), and where the host has a part in the rule, on the driver too.

The device's firmware (hal_sim.daq_device.EmulatedDaq) is driven message by message on a clock
of the test's own, so that its watchdog trips when the test says; the rules about frames are
checked on the wire, through the emulated board's pty and the emulated node's bus.
"""

from __future__ import annotations

import dataclasses
import os
import select
import time
import tty

import can
import pytest

from conditions import wait_until
from drivers.daq import DaqConfig, facts_problems
from hal_factories import LINKS, can_device, opened, serial_device
from hal_sim.daq_device import DeviceConfig, EmulatedDaq
from hal_sim.simhal import SimRigConfig
from ufmd.hal import STATUS_DEVICE_SAFE, HalCorruptFrame
from ufmd.protocol.can_frames import SYNC_ID, CanIds, FeedbackA, FeedbackB, HelloReplyAssembler, InfoPage, SampleAssembler
from ufmd.protocol.can_frames import decode as can_decode
from ufmd.protocol.can_frames import encode as can_encode
from ufmd.protocol.facts import (
    DEV_DAC_FAULT,
    DEV_ENCODER_FAULT,
    DEV_NOT_CONFIGURED,
    DEV_OUTPUT_SAFE,
    DEV_RX_ERROR,
    DEV_WATCHDOG_TRIPPED,
    PROTOCOL_VERSION,
)
from ufmd.protocol.messages import Command, Hello, HelloReply, Message, ReadRequest, SampleReply, Safe
from ufmd.protocol.serial_frames import FrameSplitter
from ufmd.protocol.serial_frames import decode as serial_decode
from ufmd.protocol.serial_frames import encode as serial_encode

WATCHDOG_MS = 100
#: Far above this shared machine's stalls: the wire tests' sessions never trip by accident.
WIRE_WATCHDOG_MS = 5000
REPLY_TIMEOUT_S = 2.0
CYCLE_T_S = 0.0  # the drivers sample on the device's clock: the cycle time a read is given is not used


class HandClock:
    """The device's clock, moved by the test."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def board(clock: HandClock | None = None, config: DeviceConfig | None = None) -> EmulatedDaq:
    return EmulatedDaq(config or DeviceConfig(clock="lockstep"), clock or HandClock())


def hello(daq: EmulatedDaq) -> HelloReply:
    return daq.handle(Hello(PROTOCOL_VERSION, WATCHDOG_MS))  # type: ignore[return-value]


def sample(daq: EmulatedDaq, seq: int) -> SampleReply:
    return daq.handle(ReadRequest(seq))  # type: ignore[return-value]


def drive_code(daq: EmulatedDaq) -> int:
    return daq.scaling.dac_code(2.0)


# -- (1) OUTPUT_SAFE: forced safe, not "at the safe code" --------------------------------------


def test_output_safe_means_forced_safe_and_commanding_exactly_0_v_clears_it():
    daq = board()
    hello(daq)
    assert sample(daq, 1).status & DEV_OUTPUT_SAFE  # HELLO forced it
    daq.handle(Command(1, daq.facts.dac_safe_code))  # 0 V, commanded
    reply = sample(daq, 2)
    assert daq.applied_volts == 0.0 and reply.command_seq == 1
    assert not reply.status & DEV_OUTPUT_SAFE  # driven, at the safe code: not forced safe
    daq.handle(Safe(2))
    assert sample(daq, 3).status & DEV_OUTPUT_SAFE


@pytest.mark.parametrize("link", sorted(LINKS))
def test_the_host_takes_a_commanded_0_v_for_driving(link):
    """The controller commands exactly 0 V while reference and angle are 0: no HalWriteError."""
    with opened(LINKS[link], DeviceConfig(clock="lockstep")) as (device, hal):
        assert hal.read(CYCLE_T_S).status & STATUS_DEVICE_SAFE
        hal.write(0.0)
        assert not hal.read(CYCLE_T_S).status & STATUS_DEVICE_SAFE
        assert device.daq.driving and device.daq.applied_volts == 0.0


# -- (2) a watchdog trip latches until SAFE or HELLO --------------------------------------------


@pytest.mark.parametrize(
    "clearing, next_seq, cleared_seq",
    [(Safe(3), 4, 3), (Hello(PROTOCOL_VERSION, WATCHDOG_MS), 1, 0)],
    ids=["SAFE", "HELLO"],
)
def test_a_watchdog_trip_holds_the_output_safe_until_safe_or_hello(clearing, next_seq, cleared_seq):
    clock = HandClock()
    daq = board(clock)
    hello(daq)
    daq.handle(Command(1, drive_code(daq)))
    clock.now_s = (WATCHDOG_MS - 1) / 1000
    assert daq.poll_watchdog() > 0 and not daq.output_is_safe
    clock.now_s = WATCHDOG_MS / 1000
    daq.poll_watchdog()
    assert daq.output_is_safe and daq.watchdog_trips == 1
    daq.handle(Command(2, drive_code(daq)))  # computed before a stall past the watchdog: stale
    for seq in (1, 2):  # every sample says so until the host clears it
        reply = sample(daq, seq)
        assert reply.status & (DEV_WATCHDOG_TRIPPED | DEV_OUTPUT_SAFE) == DEV_WATCHDOG_TRIPPED | DEV_OUTPUT_SAFE
        assert reply.command_seq == 1  # the ignored COMMAND was not applied
    assert daq.applied_volts == 0.0
    daq.handle(clearing)
    reply = sample(daq, 3)
    assert not reply.status & DEV_WATCHDOG_TRIPPED and reply.status & DEV_OUTPUT_SAFE
    assert reply.command_seq == cleared_seq
    daq.handle(Command(next_seq, drive_code(daq)))
    reply = sample(daq, 4)
    assert not reply.status & DEV_OUTPUT_SAFE and reply.command_seq == next_seq
    assert daq.applied_volts == pytest.approx(2.0, abs=daq.scaling.dac_step_volts)


# -- (3) a rejected COMMAND does not advance command_seq ---------------------------------------


def test_a_rejected_command_makes_the_output_safe_and_leaves_command_seq():
    daq = board()
    hello(daq)
    daq.handle(Command(1, drive_code(daq)))
    assert sample(daq, 1).command_seq == 1
    daq.handle(Command(2, daq.scaling.dac_max_code + 1))  # above the top code
    reply = sample(daq, 2)
    assert reply.command_seq == 1
    assert reply.status & (DEV_RX_ERROR | DEV_OUTPUT_SAFE) == DEV_RX_ERROR | DEV_OUTPUT_SAFE
    assert daq.applied_volts == 0.0
    reply = sample(daq, 3)  # RX_ERROR once; safe until the next COMMAND applied
    assert not reply.status & DEV_RX_ERROR and reply.status & DEV_OUTPUT_SAFE and reply.command_seq == 1
    daq.handle(Command(3, drive_code(daq)))
    reply = sample(daq, 4)
    assert reply.command_seq == 3 and not reply.status & DEV_OUTPUT_SAFE


# -- (3b) the rig's faults reach the host through the status bits and the clock ---------------


def test_a_dac_that_fails_is_reported_as_dac_fault_and_the_board_answers_on():
    """The rig's injected DAC failure used to raise in the board's thread, which ended it: the
    host then saw timeouts instead of the DAC fault the protocol reports."""
    daq = board()
    hello(daq)
    daq.handle(Command(1, drive_code(daq)))
    daq.rig.faults.dac_write_failure()
    daq.handle(Command(2, drive_code(daq)))
    reply = sample(daq, 1)
    assert reply.status & (DEV_DAC_FAULT | DEV_OUTPUT_SAFE) == DEV_DAC_FAULT | DEV_OUTPUT_SAFE
    assert reply.command_seq == 1 and daq.applied_volts == 0.0  # not applied
    assert not sample(daq, 2).status & DEV_DAC_FAULT  # reported once per failed COMMAND
    daq.rig.faults.clear()
    daq.handle(Command(3, drive_code(daq)))
    assert sample(daq, 3).command_seq == 3 and not daq.output_is_safe


def test_the_rigs_read_timeout_is_a_read_the_board_does_not_answer():
    daq = board()
    hello(daq)
    first = sample(daq, 1)
    daq.rig.faults.read_timeout()
    assert daq.handle(ReadRequest(2)) is None
    daq.rig.faults.clear()
    assert sample(daq, 3).t_us == first.t_us + 2 * round(daq.config.period_s * 1e6)  # the rig ran on meanwhile


def test_an_encoder_fault_and_a_stopped_clock_of_the_rig_reach_the_sample():
    daq = board()
    hello(daq)
    first = sample(daq, 1)
    daq.rig.faults.encoder_signal_lost()
    daq.rig.faults.stale_samples()
    for seq in (2, 3):
        reply = sample(daq, seq)
        assert reply.status & DEV_ENCODER_FAULT and reply.t_us == first.t_us


def test_a_board_that_lost_power_is_unconfigured_with_its_output_safe_until_a_hello():
    daq = board()
    hello(daq)
    daq.handle(Command(1, drive_code(daq)))
    assert not daq.output_is_safe
    daq.power_up()
    daq.handle(Command(2, drive_code(daq)))  # ignored: no handshake since power-up
    reply = sample(daq, 1)
    assert reply.status == DEV_NOT_CONFIGURED | DEV_OUTPUT_SAFE and reply.command_seq == 0
    assert daq.output_is_safe and daq.applied_volts == 0.0
    hello(daq)
    daq.handle(Command(1, drive_code(daq)))
    assert sample(daq, 1).command_seq == 1 and not daq.output_is_safe


# -- (4) an over-long serial frame sets RX_ERROR ------------------------------------------------


class SerialWire:
    """The host's end of an emulated board's pty, for frames no driver sends."""

    def __init__(self, port: str) -> None:
        self.fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        self.splitter = FrameSplitter()

    def send(self, message: Message) -> None:
        os.write(self.fd, serial_encode(message))

    def receive(self) -> Message:
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while (encoded := self.splitter.next_frame()) is None:
            ready, _, _ = select.select((self.fd,), (), (), max(0.0, deadline - time.monotonic()))
            if not ready:
                raise AssertionError(f"no frame from the board within {REPLY_TIMEOUT_S} s")
            self.splitter.feed(os.read(self.fd, 4096))
        return serial_decode(encoded)

    def close(self) -> None:
        os.close(self.fd)


def test_an_over_long_serial_frame_sets_rx_error_and_the_board_is_in_step_at_the_next():
    with serial_device() as device:
        wire = SerialWire(device.port)
        try:
            wire.send(Hello(PROTOCOL_VERSION, WIRE_WATCHDOG_MS))
            assert isinstance(wire.receive(), HelloReply)
            os.write(wire.fd, b"\x01" * 40 + b"\x00")  # 40 bytes before the delimiter: longer than any frame
            wait_until(lambda: device.daq.rejected_frames == 1, REPLY_TIMEOUT_S, "the board dropped the frame")
            wire.send(ReadRequest(1))
            reply = wire.receive()
            assert isinstance(reply, SampleReply) and reply.seq == 1 and reply.status & DEV_RX_ERROR
        finally:
            wire.close()


# -- (5) an unconfigured device reports command_seq 0 ----------------------------------------


def test_an_unconfigured_device_reports_command_seq_0_and_its_status_alone():
    daq = board()
    daq.handle(Command(5, drive_code(daq)))  # ignored: no session
    daq.handle(Safe(6))
    unconfigured = DEV_NOT_CONFIGURED | DEV_OUTPUT_SAFE
    assert unconfigured == 0x41
    assert sample(daq, 9) == SampleReply(9, 0, unconfigured, 0, 0, 0)
    assert daq.output_is_safe
    hello(daq)
    daq.handle(Command(1, drive_code(daq)))
    assert sample(daq, 1).command_seq == 1
    daq.handle(Hello(PROTOCOL_VERSION + 1, WATCHDOG_MS))  # another version: unconfigured again
    assert sample(daq, 2) == SampleReply(2, 0, unconfigured, 0, 0, 0)
    assert daq.output_is_safe


# -- (6) no device identity ---------------------------------------------------------------------


def test_two_boards_of_one_kind_answer_the_handshake_alike_and_the_host_takes_either():
    """Only the counter and the clock at the handshake differ, and they say nothing of which
    board it is: the port's path must (docs/serial-protocol.md, Which board)."""
    ours = hello(board())
    other = hello(board(config=DeviceConfig(clock="lockstep", encoder_start_count=1234, rig=SimRigConfig(seed=7))))
    assert ours != other
    assert dataclasses.replace(ours, counts=0, t_us=0) == dataclasses.replace(other, counts=0, t_us=0)
    assert facts_problems(DaqConfig(), other, WATCHDOG_MS) == []


# -- (7) SYNC is one of every node's identifiers for the length check -----------------------------


class CanWire:
    """A host of its own on an emulated node's virtual bus, for frames no driver sends."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.ids = CanIds(1)
        self.samples = SampleAssembler()
        self.replies = HelloReplyAssembler()

    def send_frame(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def send(self, message: Message) -> None:
        for arbitration_id, data in can_encode(message, self.ids):
            self.send_frame(arbitration_id, data)

    def receive(self) -> Message:
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while (remaining_s := deadline - time.monotonic()) > 0:
            frame = self.bus.recv(remaining_s)
            if frame is None:
                break
            part = can_decode(frame.arbitration_id, bytes(frame.data), self.ids)
            message = None
            if isinstance(part, (FeedbackA, FeedbackB)):
                message = self.samples.add(part)
            elif isinstance(part, InfoPage):
                message = self.replies.add(part)
            if message is not None:
                return message
        raise AssertionError(f"no answer from the node within {REPLY_TIMEOUT_S} s")

    def close(self) -> None:
        self.bus.shutdown()


@pytest.mark.parametrize("data", [b"", b"\x07\x00"], ids=["DLC 0", "DLC 2"])
def test_a_sync_of_another_length_is_dropped_by_the_node_and_sets_rx_error(data):
    with can_device() as device:
        wire = CanWire(device.channel)
        try:
            wire.send(Hello(PROTOCOL_VERSION, WIRE_WATCHDOG_MS))
            assert isinstance(wire.receive(), HelloReply)
            wire.send_frame(SYNC_ID, data)
            wait_until(lambda: device.daq.rejected_frames == 1, REPLY_TIMEOUT_S, "the node dropped the SYNC")
            wire.send(ReadRequest(1))
            reply = wire.receive()
            assert isinstance(reply, SampleReply) and reply.seq == 1 and reply.status & DEV_RX_ERROR
            assert device.daq.reads == 1  # the node sampled the good SYNC only
        finally:
            wire.close()


def test_the_can_driver_refuses_a_sync_of_another_length_from_another_host():
    with opened(LINKS["can"], DeviceConfig(clock="lockstep")) as (device, hal):
        other_host = CanWire(device.channel)
        try:
            other_host.send_frame(SYNC_ID, b"\x07\x00")
            with pytest.raises(HalCorruptFrame, match=r"malformed frame 0x180: SYNC: 2 data bytes, expected 1"):
                hal.read(CYCLE_T_S)
        finally:
            other_host.close()
