"""The CAN DAQ protocol's frames: identifiers, layouts, and reassembly (docs/can-protocol.md;
ufmd/protocol/ufm_daq.dbc describes node 1 for standard CAN tools).

Classic CAN, 11-bit identifiers, little-endian fields. An identifier is a function code plus the
node id (1..127), CANopen-style, except SYNC, which every node on the bus obeys. Lower
identifiers win arbitration: SAFE first, then COMMAND, then SYNC, so that an output frame
queued with a SYNC reaches the node before the node samples.

The CAN controller's own CRC-15 guards every frame, so software sees only whole frames; what it
can see wrong is an unknown layout (a wrong data length), which `CanProtocolError` reports.
That is the only exception the decoding side raises, whatever frame it is given.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from ufmd.protocol.facts import DeviceFacts
from ufmd.protocol.messages import Command, Hello, HelloReply, Message, ReadRequest, SampleReply, Safe

SAFE_BASE = 0x080
COMMAND_BASE = 0x100
SYNC_ID = 0x180
FEEDBACK_A_BASE = 0x200
FEEDBACK_B_BASE = 0x280
INFO_BASE = 0x580
HELLO_BASE = 0x600

_SAFE = struct.Struct("<B")  # seq
_COMMAND = struct.Struct("<BH")  # seq, dac_code
_SYNC = struct.Struct("<B")  # seq
_FEEDBACK_A = struct.Struct("<BBBI")  # seq, command_seq, status, counts
_FEEDBACK_B = struct.Struct("<BhI")  # seq, accel_code, t_us
_HELLO = struct.Struct("<BxH")  # protocol_version, watchdog_ms
_INFO_PAGES = (
    struct.Struct("<BBBBHxx"),  # page 0: protocol_version, encoder_bits, dac_bits, watchdog_ms
    struct.Struct("<BxHhh"),  # page 1: dac_safe_code, dac_min_mv, dac_max_mv
    struct.Struct("<BxxxI"),  # page 2: encoder_counts_per_rev
    struct.Struct("<BxxxI"),  # page 3: accel_full_scale_mm_s2
    struct.Struct("<BxxxI"),  # page 4: counts at the handshake
    struct.Struct("<BxxxI"),  # page 5: t_us at the handshake
)
INFO_PAGE_COUNT = len(_INFO_PAGES)

Frame = tuple[int, bytes]  # (arbitration id, data)

# SocketCAN's error-frame classes (linux/can/error.h), which python-can puts in the
# arbitration id of a Message with is_error_frame set.
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
ERROR_CLASS_NAMES = {
    0x001: "transmit timeout",
    0x002: "lost arbitration",
    0x004: "controller problem",
    0x008: "protocol violation",
    0x010: "transceiver problem",
    CAN_ERR_ACK: "no acknowledgement",
    CAN_ERR_BUSOFF: "bus-off",
    0x080: "bus error",
    0x100: "controller restarted",
}


class CanProtocolError(ValueError):
    """A frame with one of this protocol's identifiers but not its layout."""


@dataclass(frozen=True)
class CanIds:
    """The identifiers of one node."""

    node_id: int = 1

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"node_id = {self.node_id}: expected 1..127")

    @property
    def safe(self) -> int:
        """SAFE, host → node."""
        return SAFE_BASE + self.node_id

    @property
    def command(self) -> int:
        """COMMAND, host → node."""
        return COMMAND_BASE + self.node_id

    @property
    def feedback_a(self) -> int:
        """FEEDBACK_A, node → host: seq, command_seq, status, counts."""
        return FEEDBACK_A_BASE + self.node_id

    @property
    def feedback_b(self) -> int:
        """FEEDBACK_B, node → host: seq, accel_code, t_us."""
        return FEEDBACK_B_BASE + self.node_id

    @property
    def info(self) -> int:
        """INFO, node → host: the handshake reply's pages."""
        return INFO_BASE + self.node_id

    @property
    def hello(self) -> int:
        """HELLO, host → node."""
        return HELLO_BASE + self.node_id


# -- the parts of split messages ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FeedbackA:
    """The first half of a SampleReply."""

    seq: int
    command_seq: int
    status: int
    counts: int


@dataclass(frozen=True, slots=True)
class FeedbackB:
    """The second half of a SampleReply."""

    seq: int
    accel_code: int
    t_us: int


@dataclass(frozen=True, slots=True)
class InfoPage:
    """One page of a HelloReply: its number and its fields."""

    page: int
    values: tuple[int, ...]


Part = Message | FeedbackA | FeedbackB | InfoPage


# -- encoding --------------------------------------------------------------------------------------


def encode(message: Message, ids: CanIds) -> list[Frame]:
    """The frames that carry `message`, in the order they are sent."""
    try:
        return _encode(message, ids)
    except struct.error as exc:
        raise CanProtocolError(f"{type(message).__name__}: a field does not fit its wire type: {exc}") from None


def _encode(m: Message, ids: CanIds) -> list[Frame]:
    if isinstance(m, ReadRequest):
        return [(SYNC_ID, _SYNC.pack(m.seq))]
    if isinstance(m, Command):
        return [(ids.command, _COMMAND.pack(m.seq, m.dac_code))]
    if isinstance(m, Safe):
        return [(ids.safe, _SAFE.pack(m.seq))]
    if isinstance(m, SampleReply):
        return [
            (ids.feedback_a, _FEEDBACK_A.pack(m.seq, m.command_seq, m.status, m.counts)),
            (ids.feedback_b, _FEEDBACK_B.pack(m.seq, m.accel_code, m.t_us)),
        ]
    if isinstance(m, Hello):
        return [(ids.hello, _HELLO.pack(m.protocol_version, m.watchdog_ms))]
    f = m.facts
    pages = (
        (m.protocol_version, f.encoder_bits, f.dac_bits, m.watchdog_ms),
        (f.dac_safe_code, f.dac_min_mv, f.dac_max_mv),
        (f.encoder_counts_per_rev,),
        (f.accel_full_scale_mm_s2,),
        (m.counts,),
        (m.t_us,),
    )
    return [(ids.info, layout.pack(page, *values)) for page, (layout, values) in enumerate(zip(_INFO_PAGES, pages))]


# -- decoding --------------------------------------------------------------------------------------


def decode(arbitration_id: int, data: bytes, ids: CanIds) -> Part | None:
    """The part a frame carries, or None if its identifier is not this node's protocol."""
    if arbitration_id == SYNC_ID:
        return ReadRequest(*_unpack(_SYNC, data, "SYNC"))
    offset = arbitration_id - ids.node_id
    if offset == FEEDBACK_A_BASE:
        return FeedbackA(*_unpack(_FEEDBACK_A, data, "FEEDBACK_A"))
    if offset == FEEDBACK_B_BASE:
        return FeedbackB(*_unpack(_FEEDBACK_B, data, "FEEDBACK_B"))
    if offset == COMMAND_BASE:
        return Command(*_unpack(_COMMAND, data, "COMMAND"))
    if offset == SAFE_BASE:
        return Safe(*_unpack(_SAFE, data, "SAFE"))
    if offset == INFO_BASE:
        page = data[0] if data else -1
        if not 0 <= page < INFO_PAGE_COUNT:
            raise CanProtocolError(f"INFO from node {ids.node_id}: page {page}, expected 0..{INFO_PAGE_COUNT - 1}")
        return InfoPage(page, _unpack(_INFO_PAGES[page], data, f"INFO page {page}")[1:])
    if offset == HELLO_BASE:
        return Hello(*_unpack(_HELLO, data, "HELLO"))
    return None


def _unpack(layout: struct.Struct, data: bytes, name: str) -> tuple[int, ...]:
    if len(data) != layout.size:
        raise CanProtocolError(f"{name}: {len(data)} data bytes, expected {layout.size}")
    return layout.unpack(data)


def error_text(error_class: int) -> str:
    """The classes an error frame's identifier names, as words."""
    names = [name for bit, name in ERROR_CLASS_NAMES.items() if error_class & bit]
    return ", ".join(names) if names else f"unknown error class 0x{error_class:X}"


# -- reassembly ------------------------------------------------------------------------------------


class SampleAssembler:
    """Pairs FEEDBACK_A and FEEDBACK_B of the same SYNC into one SampleReply."""

    __slots__ = ("_a", "_b")

    def __init__(self) -> None:
        self._a: FeedbackA | None = None
        self._b: FeedbackB | None = None

    def add(self, part: FeedbackA | FeedbackB) -> SampleReply | None:
        """The SampleReply once both halves of one SYNC have come, else None."""
        if isinstance(part, FeedbackA):
            self._a = part
        else:
            self._b = part
        a, b = self._a, self._b
        if a is None or b is None or a.seq != b.seq:
            return None
        self._a = self._b = None
        return SampleReply(a.seq, a.command_seq, a.status, a.counts, b.accel_code, b.t_us)


class HelloReplyAssembler:
    """Collects the INFO pages of a handshake reply (the newest of each page)."""

    def __init__(self) -> None:
        self._pages: list[tuple[int, ...] | None] = [None] * INFO_PAGE_COUNT

    def add(self, part: InfoPage) -> HelloReply | None:
        """The HelloReply once all its pages have come, else None."""
        self._pages[part.page] = part.values
        if any(p is None for p in self._pages):
            return None
        (version, encoder_bits, dac_bits, watchdog_ms), (safe_code, dac_min, dac_max), (cpr,), (fs,), (counts,), (
            t_us,
        ) = self._pages  # type: ignore[misc]
        self._pages = [None] * INFO_PAGE_COUNT
        facts = DeviceFacts(cpr, encoder_bits, dac_bits, dac_min, dac_max, safe_code, fs)
        return HelloReply(version, watchdog_ms, facts, counts, t_us)
