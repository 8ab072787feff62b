"""The CAN DAQ driver: a DAQ node on a CAN bus, speaking docs/can-protocol.md through any
python-can interface (socketcan, pcan, kvaser, ... or `virtual` for the emulated node).

Each read sends a SYNC and waits for the node's two feedback frames; each write sends one
COMMAND. Error frames from the host's controller end the exchange: bus-off as `BusOff`, a
missing acknowledgement (no node on the bus) as `HalDisconnected`, anything else as `BusError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

import can

from drivers.daq import DaqConfig, DaqHal
from drivers.errors import BusError, BusOff
from ufmd.hal import HalCorruptFrame, HalDisconnected
from ufmd.protocol.can_frames import (
    CAN_ERR_ACK,
    CAN_ERR_BUSOFF,
    CanIds,
    CanProtocolError,
    FeedbackA,
    FeedbackB,
    HelloReplyAssembler,
    InfoPage,
    SampleAssembler,
    decode,
    encode,
    error_text,
)
from ufmd.protocol.messages import Message

#: How long a send may wait for room in the controller's transmit queue.
SEND_TIMEOUT_S = 0.001


@dataclass(frozen=True, kw_only=True)
class CanDaqConfig(DaqConfig):
    """The [can] table: which python-can interface and channel, and the node (the session's
    timing and the [can.ranges] sub-table are DaqConfig's)."""

    interface: str = "socketcan"  # any python-can interface name; "virtual" reaches only this process
    channel: str = "can0"
    bitrate: int = 1_000_000  # passed to interfaces that set it; socketcan's is set with `ip link`
    node_id: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.interface or not self.channel:
            raise ValueError("interface and channel: expected python-can names, e.g. \"socketcan\" and \"can0\"")
        if not 10_000 <= self.bitrate <= 1_000_000:
            raise ValueError(f"bitrate = {self.bitrate}: expected 10000 .. 1000000 bit/s (classic CAN)")
        CanIds(self.node_id)


class CanDaq(DaqHal):
    """The CAN node's driver: the HAL contract over one node on a python-can bus."""

    config_type: ClassVar[type] = CanDaqConfig

    def __init__(self, config: CanDaqConfig, period_s: float) -> None:
        label = f"can {config.interface}:{config.channel} node {config.node_id}"
        super().__init__(config, "can", label, period_s)
        self.ids = CanIds(config.node_id)
        self._bus: can.BusABC | None = None
        self._samples = SampleAssembler()
        self._replies = HelloReplyAssembler()

    def _connect(self) -> None:
        config = self.config
        try:
            self._bus = can.Bus(
                interface=config.interface,  # type: ignore[attr-defined]
                channel=config.channel,  # type: ignore[attr-defined]
                bitrate=config.bitrate,  # type: ignore[attr-defined]
                receive_own_messages=False,
            )
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise HalDisconnected(f"{self.label}: cannot open the bus: {exc}") from None
        self._samples = SampleAssembler()
        self._replies = HelloReplyAssembler()

    def _disconnect(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # the interface may be gone already; there is nothing left to release
                pass

    def _flush(self) -> None:
        bus = self._bus
        while bus.recv(0.0) is not None:  # type: ignore[union-attr]
            pass

    def _send(self, message: Message) -> None:
        bus = self._bus
        try:
            for arbitration_id, data in encode(message, self.ids):
                bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False), SEND_TIMEOUT_S)  # type: ignore[union-attr]
        except can.CanError as exc:
            raise BusError(f"{self.label}: transmit failed: {exc}") from None

    def _next_message(self, deadline_ns: int) -> Message | None:
        bus = self._bus
        while True:
            remaining_ns = deadline_ns - time.monotonic_ns()
            if remaining_ns <= 0:
                return None
            try:
                frame = bus.recv(remaining_ns * 1e-9)  # type: ignore[union-attr]
            except can.CanError as exc:
                raise HalDisconnected(f"{self.label}: receive failed: {exc}") from None
            if frame is None:
                return None
            if frame.is_error_frame:
                raise self._bus_error(frame.arbitration_id)
            if frame.is_extended_id or frame.is_remote_frame:
                continue  # not this protocol's
            try:
                part = decode(frame.arbitration_id, bytes(frame.data), self.ids)
            except CanProtocolError as exc:
                raise HalCorruptFrame(f"{self.label}: malformed frame 0x{frame.arbitration_id:03X}: {exc}") from None
            if isinstance(part, (FeedbackA, FeedbackB)):
                message = self._samples.add(part)
            elif isinstance(part, InfoPage):
                message = self._replies.add(part)
            else:
                continue  # host → node frames of another host, or other traffic
            if message is not None:
                return message

    def _bus_error(self, error_class: int) -> Exception:
        text = f"{self.label}: error frame: {error_text(error_class)}"
        if error_class & CAN_ERR_BUSOFF:
            return BusOff(text + ": the controller has left the bus")
        if error_class & CAN_ERR_ACK:
            return HalDisconnected(text + ": no node acknowledged, the node is off or the bus is open")
        return BusError(text)
