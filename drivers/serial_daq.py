"""The serial DAQ driver: a microcontroller board on a (USB) serial port, speaking the protocol
of docs/serial-protocol.md.

pyserial opens the port (exclusively: a second process gets a clear error, not a share of the
bytes) and sets it raw; the exchange itself uses select() and os.read/os.write on the port's
non-blocking descriptor, because pyserial's own read timeout is reconfigured with tcsetattr
each time it changes, and every exchange has a deadline of its own.
"""

from __future__ import annotations

import os
import select
import time
from dataclasses import dataclass
from typing import ClassVar

import serial

from drivers.daq import DaqConfig, DaqHal
from ufmd.hal import HalCorruptFrame, HalDisconnected, HalTimeout
from ufmd.protocol.messages import Message
from ufmd.protocol.serial_frames import FrameError, FrameSplitter, decode, encode

READ_CHUNK_BYTES = 4096


@dataclass(frozen=True, kw_only=True)
class SerialDaqConfig(DaqConfig):
    """The [serial] table: the board's port and line rate (the session's timing and the
    [serial.ranges] sub-table are DaqConfig's)."""

    port: str = ""  # e.g. /dev/serial/by-id/usb-…-if00 (stable across replugging) or /dev/ttyACM0
    baudrate: int = 1_000_000  # a USB CDC device ignores it; a USB-UART bridge needs the board's

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.port:
            raise ValueError("port: expected the device's path, e.g. port = \"/dev/ttyACM0\"")
        if self.baudrate < 1:
            raise ValueError(f"baudrate = {self.baudrate}: expected > 0")


class SerialDaq(DaqHal):
    """The serial board's driver: the HAL contract over one serial port."""

    config_type: ClassVar[type] = SerialDaqConfig

    def __init__(self, config: SerialDaqConfig, period_s: float) -> None:
        super().__init__(config, "serial", f"serial {config.port}", period_s)
        self.port = config.port
        self._serial: serial.Serial | None = None
        self._fd = -1
        self._splitter = FrameSplitter()

    def _connect(self) -> None:
        try:
            self._serial = serial.Serial(
                self.port, self.config.baudrate, timeout=0, write_timeout=0, exclusive=True  # type: ignore[attr-defined]
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HalDisconnected(f"{self.label}: cannot open the port: {exc}") from None
        self._fd = self._serial.fileno()

    def _disconnect(self) -> None:
        port, self._serial, self._fd = self._serial, None, -1
        if port is not None:
            try:
                port.close()
            except Exception:  # the port may be gone already; there is nothing left to release
                pass

    def _flush(self) -> None:
        self._serial.reset_input_buffer()  # type: ignore[union-attr]
        self._splitter.clear()
        self._write(b"\x00")  # ends whatever partial frame the device holds: it resynchronises

    def _send(self, message: Message) -> None:
        self._write(encode(message))

    def _write(self, data: bytes) -> None:
        try:
            written = os.write(self._fd, data)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            raise HalDisconnected(f"{self.label}: write failed: {exc.strerror}: the device is gone") from None
        if written != len(data):
            raise HalTimeout(f"{self.label}: output buffer full: the device is not reading its input")

    def _next_message(self, deadline_ns: int) -> Message | None:
        splitter = self._splitter
        fd = self._fd
        while True:
            try:
                encoded = splitter.next_frame()
                if encoded is not None:
                    return decode(encoded)
            except FrameError as exc:
                raise HalCorruptFrame(f"{self.label}: corrupt frame: {exc}") from None
            remaining_ns = deadline_ns - time.monotonic_ns()
            if remaining_ns <= 0:
                return None
            try:
                ready, _, _ = select.select((fd,), (), (), remaining_ns * 1e-9)
                if not ready:
                    return None
                data = os.read(fd, READ_CHUNK_BYTES)
            except OSError as exc:
                raise HalDisconnected(f"{self.label}: read failed: {exc.strerror}: the device is gone") from None
            if not data:
                raise HalDisconnected(f"{self.label}: the device hung up (end of file on the port)")
            splitter.feed(data)
