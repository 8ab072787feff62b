"""The messages a host and a DAQ device exchange, whatever the link.

The serial protocol carries each as one frame; the CAN protocol splits a `SampleReply` into two
frames and a `HelloReply` into pages. Sequence numbers are one byte and wrap: `ReadRequest.seq`
is echoed by the `SampleReply` it asks for, and `Command.seq` / `Safe.seq` count the output
frames, so that a sample also says which output frame the device applied last.
"""

from __future__ import annotations

from dataclasses import dataclass

from ufmd.protocol.facts import DeviceFacts

SEQ_MODULUS = 256


@dataclass(frozen=True, slots=True)
class Hello:
    """Host → device: start a session; arms the watchdog for `watchdog_ms` and holds the output
    safe. Resets both sequence counters (the next output frame is seq 1)."""

    protocol_version: int
    watchdog_ms: int


@dataclass(frozen=True, slots=True)
class HelloReply:
    """Device → host: its protocol version and facts, the watchdog it armed, and its counter and
    clock at the handshake (the host takes that count as the hub's zero)."""

    protocol_version: int
    watchdog_ms: int
    facts: DeviceFacts
    counts: int
    t_us: int


@dataclass(frozen=True, slots=True)
class ReadRequest:
    """Host → device: sample the sensors now and reply."""

    seq: int


@dataclass(frozen=True, slots=True)
class SampleReply:
    """Device → host: the sensors when the ReadRequest arrived, and the device's status."""

    seq: int  # the ReadRequest's
    command_seq: int  # the last Command or Safe applied
    status: int  # ufmd.protocol.facts DEV_* bits
    counts: int  # the encoder counter, modulo 2**encoder_bits
    accel_code: int  # signed 16-bit ADC code
    t_us: int  # the device's clock at sampling, in µs, modulo 2**32


@dataclass(frozen=True, slots=True)
class Command:
    """Host → device: drive the DAC at `dac_code` until the next output frame."""

    seq: int
    dac_code: int


@dataclass(frozen=True, slots=True)
class Safe:
    """Host → device: drive the safe code now."""

    seq: int


Message = Hello | HelloReply | ReadRequest | SampleReply | Command | Safe
