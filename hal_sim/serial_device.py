"""An emulated serial DAQ board on a pseudo-terminal, speaking docs/serial-protocol.md.

The board holds the pty's master side; `port` is the slave's path, which a driver opens as it
would /dev/ttyACM0. The board keeps its own descriptor of the slave open, as a USB device stays
present when the host closes the port; an injected disconnection closes the master, which the
host sees as a hang-up.
"""

from __future__ import annotations

import errno
import os
import select
import tty
from typing import Iterable

from hal_sim.daq_device import DeviceConfig
from hal_sim.device_link import DeviceLink
from ufmd.protocol.messages import Message
from ufmd.protocol.serial_frames import FrameError, FrameSplitter, decode, frame, pack, seal

READ_CHUNK_BYTES = 4096


class SerialDevice(DeviceLink):
    """An emulated board on a new pty (`port`), behind the symlink `link_path` if given; `start()`
    makes it answer."""

    def __init__(self, config: DeviceConfig | None = None, link_path: str | None = None) -> None:
        super().__init__(config or DeviceConfig(), "ufmd-serial-device")
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self.link_path = link_path
        self._splitter = FrameSplitter()
        if link_path is not None:
            try:
                if os.path.islink(link_path):
                    os.unlink(link_path)  # a stale link of an earlier board
                os.symlink(self.port, link_path)
            except OSError:
                self.link_path = None
                self._release()
                raise

    def _receive(self, timeout_s: float) -> Iterable[Message]:
        ready, _, _ = select.select((self._master,), (), (), timeout_s)
        if not ready:
            return ()
        try:
            data = os.read(self._master, READ_CHUNK_BYTES)
        except BlockingIOError:
            return ()
        except OSError as exc:
            if exc.errno == errno.EIO:  # no process holds the slave open: nothing to read
                return ()
            raise
        self._splitter.feed(data)
        return self._messages()

    def _messages(self) -> list[Message]:
        messages = []
        while True:
            try:
                encoded = self._splitter.next_frame()
                if encoded is None:
                    return messages
                messages.append(decode(encoded))
            except FrameError:
                self.daq.reject_frame()

    def _encode(self, reply: Message, corrupt: bool) -> bytes:
        sealed = seal(pack(reply))
        if corrupt:  # one bit of the payload flipped after the CRC was computed: always detected
            damaged = bytearray(sealed)
            damaged[(len(sealed) - 2) // 2] ^= 0x01
            sealed = bytes(damaged)
        return frame(sealed)

    def _transmit(self, frames: bytes) -> None:
        if self._left:
            return
        try:
            os.write(self._master, frames)
        except BlockingIOError:
            pass  # the host does not read: the bytes are lost, as in a UART's full buffer

    def _leave(self) -> None:
        os.close(self._master)

    def _release(self) -> None:
        if not self._left:
            self._left = True
            os.close(self._master)
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1
        if self.link_path is not None and os.path.islink(self.link_path):
            os.unlink(self.link_path)
            self.link_path = None
