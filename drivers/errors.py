"""The HalError subclasses only the DAQ drivers raise, each saying what failed."""

from __future__ import annotations

from ufmd.hal import HalCorruptFrame, HalDisconnected, HalError, HalTimeout


class SequenceGap(HalCorruptFrame):
    """A reply or an output frame went missing: sequence numbers do not follow."""


class DeviceMismatch(HalError):
    """The device's handshake does not match the configuration (another board, another
    protocol version, another watchdog): the driver refuses to drive it."""


class WatchdogTripped(HalTimeout):
    """The device's own watchdog made its output safe: output frames came too late."""

    transient = False  # the device stopped obeying the host: not one lost sample


class BusError(HalError):
    """The CAN controller reports errors on the bus (error frames, failed transmissions)."""

    transient = True  # a damaged frame on the bus; persistent errors exhaust the miss budget


class BusOff(HalDisconnected):
    """The CAN controller went bus-off: it has left the bus and sends nothing."""
