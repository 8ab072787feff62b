"""The link between the control process and its bus process: msgpack maps over a Unix
SOCK_SEQPACKET socket pair, where each send is one message, delivered whole and in order.

The control process's end never blocks: `send` drops a message the socket cannot take at once
and counts it, `receive_nowait` returns None when nothing waits. The bus process waits on its
end with `receive(timeout_s)`. Either end learns that the other is gone from `LinkClosed`.

Messages are maps with a "kind":
    control → bus: "setup" (first), "status", "state", "reply", "bye"
    bus → control: "ready" or "failed" (once, after the setup), "request"
"""

from __future__ import annotations

import select
import socket
from typing import Any

import msgpack

MAX_MESSAGE_BYTES = 1 << 20


class LinkClosed(ConnectionError):
    """The process at the other end has gone."""


class Link:
    def __init__(self, sock: socket.socket) -> None:
        self.socket = sock
        self.dropped = 0  # messages `send` could not put on the socket at once
        self._buffer = bytearray(MAX_MESSAGE_BYTES)  # received into, so that polling allocates nothing
        self._view = memoryview(self._buffer)

    @classmethod
    def pair(cls) -> tuple[Link, socket.socket]:
        """This end, and the other end's socket to hand to a child process (inheritable)."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        theirs.set_inheritable(True)
        return cls(ours), theirs

    @classmethod
    def from_fd(cls, fd: int) -> Link:
        return cls(socket.socket(fileno=fd))

    def send(self, message: dict[str, Any]) -> bool:
        """Put the message on the link without waiting; False (and counted) if it is full."""
        data = msgpack.packb(message, use_bin_type=True)
        try:
            self.socket.send(data, socket.MSG_DONTWAIT)
        except BlockingIOError:
            self.dropped += 1
            return False
        except OSError as exc:  # EPIPE, ECONNRESET, EBADF: the other end or this one is gone
            raise LinkClosed(f"link closed: {exc.strerror or exc}") from None
        return True

    def receive_nowait(self) -> dict[str, Any] | None:
        try:
            size = self.socket.recv_into(self._buffer, MAX_MESSAGE_BYTES, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
        except OSError as exc:
            raise LinkClosed(f"link closed: {exc.strerror or exc}") from None
        return self._decode(self._view[:size])

    def receive(self, timeout_s: float) -> dict[str, Any] | None:
        """The next message, or None when none came within `timeout_s`."""
        readable, _, _ = select.select([self.socket], [], [], timeout_s)
        return self.receive_nowait() if readable else None

    def fileno(self) -> int:
        return self.socket.fileno()

    def close(self) -> None:
        self.socket.close()

    @staticmethod
    def _decode(data: memoryview) -> dict[str, Any]:
        if not data:
            raise LinkClosed("link closed: the other end has gone")
        message = msgpack.unpackb(data, raw=False)
        if not isinstance(message, dict) or "kind" not in message:
            raise ValueError(f"not a link message: {message!r:.200}")
        return message
