"""Faults of the link between a host and an emulated DAQ device, switched on by tests.

Counted faults hit the next `count` frames (`ALL` for every frame until `clear()`); the link's
thread takes them one at a time, so the test thread may switch them at any moment. Rig faults
(a stuck encoder, ...) are the simulated rig's own (hal_sim.faults), reached as
`device.daq.rig.faults`.
"""

from __future__ import annotations

import threading

ALL = -1


class LinkFaults:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.clear()

    def clear(self) -> None:
        with self._lock:
            self._drop_replies = 0
            self._corrupt_replies = 0
            self._drop_commands = 0
            self.reply_delay_s = 0.0
            self.disconnected = False
            self._power_losses = 0
            self._bus_events: list[str] = []

    # -- switching faults on (any thread) ----------------------------------------------------

    def drop_replies(self, count: int = ALL) -> None:
        """The device's replies are lost (the host times out)."""
        with self._lock:
            self._drop_replies = count

    def corrupt_replies(self, count: int = 1) -> None:
        """One bit of each reply's payload is flipped on the way (the host's CRC check fails)."""
        with self._lock:
            self._corrupt_replies = count

    def delay_replies(self, seconds: float) -> None:
        """Every reply leaves `seconds` late (beyond the host's deadline, it times out)."""
        self.reply_delay_s = seconds

    def drop_commands(self, count: int = 1) -> None:
        """Output frames from the host are lost before the device applies them."""
        with self._lock:
            self._drop_commands = count

    def disconnect(self) -> None:
        """The device leaves: the serial port hangs up, the CAN node leaves the bus."""
        self.disconnected = True

    def lose_power(self) -> None:
        """The board loses power for a moment and starts afresh: unconfigured, its output safe."""
        with self._lock:
            self._power_losses += 1

    def bus_error(self) -> None:
        """CAN only: the host's controller reports an error frame (a protocol violation)."""
        with self._lock:
            self._bus_events.append("error")

    def bus_off(self) -> None:
        """CAN only: the host's controller reports that it went bus-off."""
        with self._lock:
            self._bus_events.append("bus-off")

    # -- taking them (the link's thread) -----------------------------------------------------

    def take_drop_reply(self) -> bool:
        return self._consume("_drop_replies")

    def take_corrupt_reply(self) -> bool:
        return self._consume("_corrupt_replies")

    def take_drop_command(self) -> bool:
        return self._consume("_drop_commands")

    def take_power_loss(self) -> bool:
        return self._consume("_power_losses")

    def take_bus_events(self) -> list[str]:
        with self._lock:
            events, self._bus_events = self._bus_events, []
            return events

    def _consume(self, counter: str) -> bool:
        """Whether the fault hits this frame; counts it off."""
        with self._lock:
            left = getattr(self, counter)
            if left == 0:
                return False
            if left > 0:
                setattr(self, counter, left - 1)
            return True
