"""The thread that runs an emulated DAQ board on its link: it receives the host's messages,
lets the board's firmware (hal_sim.daq_device) answer them, keeps the watchdog polled, and puts
the link's injected faults (hal_sim.link_faults) on the replies.

A link subclass (serial_device, can_device) only turns messages into frames and back.
"""

from __future__ import annotations

import abc
import heapq
import itertools
import logging
import math
import os
import threading
import time
from typing import Any, Iterable

from hal_sim.daq_device import DeviceConfig, EmulatedDaq
from hal_sim.link_faults import LinkFaults
from ufmd.protocol.messages import Command, Message, Safe

#: The longest the thread waits for a frame before it looks at the watchdog and its faults again.
MAX_WAIT_S = 0.02
#: How long close() waits for the thread.
log = logging.getLogger("ufmd.sim_device")

JOIN_TIMEOUT_S = 5.0


class DeviceLink(abc.ABC):
    """An emulated device (`daq`, its firmware) on a link, with the link's faults (`faults`), run
    by a thread of its own between `start()` and `close()`."""

    def __init__(self, config: DeviceConfig, thread_name: str) -> None:
        self.daq = EmulatedDaq(config)
        self.faults = LinkFaults()
        self.error: BaseException | None = None  # what ended the thread, if not close()
        self._pending: list[tuple[float, int, Any]] = []  # delayed replies: (due, order, frames)
        self._order = itertools.count()
        self._stop = threading.Event()
        self._left = False
        self._fifo_priority = 0
        self._thread = threading.Thread(target=self._run, name=thread_name, daemon=True)

    def start(self, fifo_priority: int = 0) -> DeviceLink:
        """Start the device's thread; with `fifo_priority`, under SCHED_FIFO at that priority, as
        hardware would answer whatever else the host runs (refused: logged, run anyway)."""
        self._fifo_priority = fifo_priority
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and release the link. Idempotent."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(JOIN_TIMEOUT_S)
        self._release()

    def __enter__(self) -> DeviceLink:
        return self if self._thread.ident is not None else self.start()  # started already, or now

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        """The device's thread is alive (it ends at close(), or on a failure kept in `error`)."""
        return self._thread.is_alive()

    @property
    def left(self) -> bool:
        """The device has left its link (the injected disconnection)."""
        return self._left

    @property
    def delayed_replies(self) -> int:
        """Replies held back by an injected delay, not yet sent."""
        return len(self._pending)

    # -- what a link provides ----------------------------------------------------------------

    @abc.abstractmethod
    def _receive(self, timeout_s: float) -> Iterable[Message]:
        """The host's messages that arrive within `timeout_s` (damaged frames go to
        `self.daq.reject_frame()`)."""

    @abc.abstractmethod
    def _encode(self, reply: Message, corrupt: bool) -> Any:
        """`reply` as the link's frames, damaged on the way if `corrupt`."""

    @abc.abstractmethod
    def _transmit(self, frames: Any) -> None:
        """Send encoded frames; a full link drops them, as a UART overflow would."""

    @abc.abstractmethod
    def _leave(self) -> None:
        """Disconnect from the host (the injected disconnection)."""

    @abc.abstractmethod
    def _release(self) -> None:
        """Free the link's resources after the thread has ended. Idempotent."""

    # -- the thread --------------------------------------------------------------------------

    def _run(self) -> None:
        if self._fifo_priority:
            try:
                os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(self._fifo_priority))
            except OSError as exc:
                log.warning("emulated device: SCHED_FIFO %d refused (%s); running without", self._fifo_priority, exc.strerror)
        try:
            while not self._stop.is_set():
                if self.faults.disconnected and not self._left:
                    self._left = True
                    self._leave()
                if self.faults.take_power_loss():
                    self.daq.power_up()
                wait_s = min(self.daq.poll_watchdog(), self._send_due(), MAX_WAIT_S)
                if self._left:
                    self._stop.wait(wait_s)
                    continue
                for message in self._receive(wait_s):
                    self._dispatch(message)
        except BaseException as exc:  # kept for the test that owns this device to see
            self.error = exc

    def _dispatch(self, message: Message) -> None:
        if isinstance(message, (Command, Safe)) and self.faults.take_drop_command():
            return
        reply = self.daq.handle(message)
        if reply is None or self.faults.take_drop_reply():
            return
        frames = self._encode(reply, self.faults.take_corrupt_reply())
        delay_s = self.faults.reply_delay_s
        if delay_s > 0:
            heapq.heappush(self._pending, (time.monotonic() + delay_s, next(self._order), frames))
        else:
            self._transmit(frames)

    def _send_due(self) -> float:
        """Send the delayed replies that are due; the seconds until the next one (inf if none)."""
        pending = self._pending
        while pending:
            wait_s = pending[0][0] - time.monotonic()
            if wait_s > 0:
                return wait_s
            self._transmit(heapq.heappop(pending)[2])
        return math.inf
