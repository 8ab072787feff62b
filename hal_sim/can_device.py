"""An emulated CAN DAQ node on a python-can bus, speaking docs/can-protocol.md.

python-can's `virtual` interface connects the buses of one process only, so with it the node
and the driver share a process (the tests, bench/drivers.py); with an interface that reaches
other processes (socketcan on vcan0 or a real adapter) the node stands alone, like the board.

Faults the host's CAN controller would report (error frames, bus-off, frames nobody
acknowledged when the node is gone) are put on the bus as SocketCAN-style error frames, since
a virtual bus has no controller to raise them.
"""

from __future__ import annotations

from typing import Iterable

import can

from hal_sim.daq_device import DeviceConfig
from hal_sim.device_link import DeviceLink
from ufmd.protocol.can_frames import CAN_ERR_ACK, CAN_ERR_BUSOFF, CanIds, CanProtocolError, Frame, decode, encode
from ufmd.protocol.messages import Command, Hello, Message, ReadRequest, Safe

_HOST_MESSAGES = (Hello, ReadRequest, Command, Safe)
_CAN_ERR_PROT = 0x008
_CAN_ERR_BUSERROR = 0x080
_BUS_EVENT_CLASSES = {"error": _CAN_ERR_PROT | _CAN_ERR_BUSERROR, "bus-off": CAN_ERR_BUSOFF}


class CanDevice(DeviceLink):
    """An emulated node `node_id` on `interface`:`channel`; `start()` puts it on the bus."""

    def __init__(
        self,
        config: DeviceConfig | None = None,
        channel: str = "ufm",
        node_id: int = 1,
        interface: str = "virtual",
    ) -> None:
        super().__init__(config or DeviceConfig(), "ufmd-can-device")
        self.ids = CanIds(node_id)
        self.interface = interface
        self.channel = channel
        self._bus: can.BusABC | None = can.Bus(interface=interface, channel=channel, receive_own_messages=False)

    def _receive(self, timeout_s: float) -> Iterable[Message]:
        frame = self._bus.recv(timeout_s)  # type: ignore[union-attr]
        for event in self.faults.take_bus_events():  # before any reply to `frame`: the host sees it now
            self._post_error_frame(_BUS_EVENT_CLASSES[event])
        if frame is None or frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            return ()
        try:
            part = decode(frame.arbitration_id, bytes(frame.data), self.ids)
        except CanProtocolError:
            self.daq.reject_frame()
            return ()
        return (part,) if isinstance(part, _HOST_MESSAGES) else ()

    def _encode(self, reply: Message, corrupt: bool) -> list[Frame]:
        frames = encode(reply, self.ids)
        if corrupt:  # the last frame one data byte short: a layout the host must refuse
            arbitration_id, data = frames[-1]
            frames[-1] = (arbitration_id, data[:-1])
        return frames

    def _transmit(self, frames: list[Frame]) -> None:
        bus = self._bus
        if bus is None:
            return
        for arbitration_id, data in frames:
            try:
                bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
            except can.CanOperationError:
                return  # nobody to receive it, as on a real bus without the host

    def _post_error_frame(self, error_class: int) -> None:
        self._bus.send(can.Message(arbitration_id=error_class, is_error_frame=True, data=bytes(8)))  # type: ignore[union-attr]

    def _leave(self) -> None:
        self._post_error_frame(CAN_ERR_ACK)  # the host's next frames go unacknowledged
        self._shutdown()

    def _release(self) -> None:
        self._shutdown()

    def _shutdown(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()
