"""The driver logic both DAQ links share, as python-can's BusABC shares it between interfaces:
the handshake and its checks, sequence numbers, deadlines, scaling, and the device's status.

A link (serial_daq, can_daq) only moves messages: it connects, sends one `ufmd.protocol.messages`
message, and hands back the next message from the device before a deadline.

The cycle: `read(cycle_t_s)` sends a ReadRequest and waits, until the exchange's deadline, for the
SampleReply that echoes it; `write(volts)` sends a Command and does not wait, so the motor gets
its voltage as soon as it is computed; the next sample says which output frame the device
applied last, which reveals a lost one. `safe()` sends a Safe frame. The device's watchdog
makes its output safe by itself when no output frame arrives in time (docs/*-protocol.md).
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field

from drivers.errors import DeviceMismatch, SequenceGap, WatchdogTripped
from drivers.unwrap import Unwrapper
from ufmd.hal import (
    STATUS_ACCEL_SATURATED,
    STATUS_DEVICE_SAFE,
    STATUS_ENCODER_FAULT,
    DeviceRanges,
    Hal,
    HalCorruptFrame,
    HalDisconnected,
    HalError,
    HalOutOfRange,
    HalTimeout,
    HalWriteError,
    Sample,
)
from ufmd.protocol.facts import (
    DEV_ACCEL_SATURATED,
    DEV_DAC_FAULT,
    DEV_ENCODER_FAULT,
    DEV_NOT_CONFIGURED,
    DEV_OUTPUT_SAFE,
    DEV_RX_ERROR,
    DEV_WATCHDOG_TRIPPED,
    PROTOCOL_VERSION,
    WATCHDOG_MS_MAX,
    DeviceFacts,
    dac_problems,
)
from ufmd.protocol.messages import SEQ_MODULUS, Command, Hello, HelloReply, Message, ReadRequest, SampleReply, Safe
from ufmd.protocol.scaling import Scaling
from ufmd.typed import ConfigError

#: Device status bits that end the exchange with a HalError.
_ERROR_BITS = DEV_NOT_CONFIGURED | DEV_WATCHDOG_TRIPPED | DEV_DAC_FAULT | DEV_RX_ERROR
#: How often the handshake is sent again while the device does not answer (it may be booting).
HELLO_RETRY_S = 0.1
#: A read's deadline, in loop periods, unless configured.
DEFAULT_TIMEOUT_PERIODS = 0.75


@dataclass(frozen=True, kw_only=True)
class DaqConfig:
    """What both drivers' tables ([serial], [can]) share: the protocol session's timing, and in
    a `ranges` sub-table ([serial.ranges], [can.ranges]) the device the rig has.

    The device's ranges are stated, not only learnt from the handshake, because the daemon needs
    them before it opens the device (to check the PID's output limits against the DAC); the
    handshake then checks that the device is the one configured.
    """

    # A read's deadline; None: 3/4 of the loop period, the latest a sample still leaves time to
    # compute and write within the period. A later one is a miss (ufmd.safety: counted, budgeted).
    exchange_timeout_s: float | None = None
    open_timeout_s: float = 2.0  # how long open() waits for the handshake reply
    # The device drives its output safe after this long without an output frame: the backstop
    # for a host that is gone, so longer than the host's own budget for a late wake ([safety]
    # max_late_s, 0.2 s), which faults first, with its reason, when the host is only slow.
    watchdog_s: float = 0.25
    zero_at_open: bool = True  # the hub angle is 0 where it stands at open(); else the device's own zero
    ranges: DeviceRanges = field(default_factory=DeviceRanges)

    def __post_init__(self) -> None:
        if self.exchange_timeout_s is not None and not 1e-5 <= self.exchange_timeout_s <= 10.0:
            raise ValueError(f"exchange_timeout_s = {self.exchange_timeout_s!r}: expected 1e-5 .. 10 s")
        if not 0.0 < self.open_timeout_s <= 60.0:
            raise ValueError(f"open_timeout_s = {self.open_timeout_s!r}: expected > 0 and <= 60 s")
        if not 0.001 <= self.watchdog_s <= WATCHDOG_MS_MAX / 1000:
            raise ValueError(
                f"watchdog_s = {self.watchdog_s!r}: expected 0.001 .. {WATCHDOG_MS_MAX / 1000:g} s (whole ms)"
            )
        problems = dac_problems(self.ranges.dac_bits, self.ranges.dac_range_volts)
        if problems:
            raise ValueError("ranges: " + "; ".join(problems))

    def check_period(self, period_s: float, table: str) -> None:
        """Refuse timing that cannot work at the loop period `period_s`."""
        if self.watchdog_s < 2.0 * period_s:
            raise ConfigError(
                f"[{table}] watchdog_s = {self.watchdog_s:g} s is shorter than two loop periods "
                f"({2 * period_s:g} s): the device would go safe between two cycles"
            )

    def timeout_s(self, period_s: float) -> float:
        """A read's deadline at the loop period `period_s`."""
        return self.exchange_timeout_s if self.exchange_timeout_s is not None else DEFAULT_TIMEOUT_PERIODS * period_s


def expected_facts(ranges: DeviceRanges) -> dict[str, int]:
    """The handshake's facts that must equal the configured ranges."""
    lo, hi = ranges.dac_range_volts
    return {
        "encoder_counts_per_rev": ranges.encoder_counts_per_rev,
        "dac_bits": ranges.dac_bits,
        "dac_min_mv": round(lo * 1000),
        "dac_max_mv": round(hi * 1000),
        "accel_full_scale_mm_s2": round(ranges.accel_range_mps2 * 1000),
    }


def facts_problems(config: DaqConfig, reply: HelloReply, watchdog_ms: int) -> list[str]:
    """Why the device that sent `reply` is not the configured one (empty if it is)."""
    if reply.protocol_version != PROTOCOL_VERSION:
        return [f"the device speaks protocol version {reply.protocol_version}, this driver {PROTOCOL_VERSION}"]
    facts = reply.facts
    problems = facts.problems()
    for name, expected in expected_facts(config.ranges).items():
        reported = getattr(facts, name)
        if reported != expected:
            problems.append(f"{name}: the device reports {reported}, the configuration says {expected}")
    if reply.watchdog_ms != watchdog_ms:
        problems.append(f"the device armed a {reply.watchdog_ms} ms watchdog, {watchdog_ms} ms were asked for")
    if not problems:
        scaling = Scaling(facts)
        safe_volts = scaling.dac_volts(facts.dac_safe_code)
        if abs(safe_volts) > 0.5 * scaling.dac_step_volts:
            problems.append(f"the device's safe code {facts.dac_safe_code} gives {safe_volts:+.4f} V, not 0 V")
    return problems


class DaqHal(Hal):
    """A DAQ behind the HAL contract, over a link that subclasses provide."""

    def __init__(self, config: DaqConfig, name: str, label: str, period_s: float) -> None:
        """`name` is the backend's (HalInfo.name, the config table); `label` names the device in
        error messages (e.g. "serial /dev/ttyACM0")."""
        config.check_period(period_s, name)
        self.config = config
        self.info = config.ranges.info(name, config.watchdog_s)
        self.label = label
        self.period_s = period_s
        self.exchange_timeout_s = config.timeout_s(period_s)
        self._timeout_ns = round(self.exchange_timeout_s * 1e9)
        self._watchdog_ms = round(config.watchdog_s * 1000)
        self._lo, self._hi = config.ranges.dac_range_volts
        self._open = False
        self._scaling: Scaling | None = None
        self._counts = Unwrapper(32)
        self._clock_us = Unwrapper(32)
        self._read_seq = 0
        self.late_samples = 0
        self._output_seq = 0  # the last output frame (Command or Safe) sent
        self._driving = False  # the last output frame sent was a Command
        self.device_facts: DeviceFacts | None = None

    # -- the link: what subclasses provide ------------------------------------------------------

    @abc.abstractmethod
    def _connect(self) -> None:
        """Acquire the port or bus; raise a HalError that says why not."""

    @abc.abstractmethod
    def _disconnect(self) -> None:
        """Release the port or bus. Never raises."""

    @abc.abstractmethod
    def _flush(self) -> None:
        """Discard whatever the device sent before now (before a handshake)."""

    @abc.abstractmethod
    def _send(self, message: Message) -> None:
        """Put `message` on the link without waiting for any answer; raise a HalError if it cannot go."""

    @abc.abstractmethod
    def _next_message(self, deadline_ns: int) -> Message | None:
        """The next message from the device, or None once time.monotonic_ns() passes `deadline_ns`.
        Raises HalCorruptFrame for a damaged frame and HalDisconnected if the link is gone."""

    # -- the contract ----------------------------------------------------------------------------

    def open(self) -> None:
        """Connect, then handshake: HELLO (again every HELLO_RETRY_S) until the device answers
        within `open_timeout_s` (else HalTimeout), and refuse a device whose answer differs from
        the configuration (DeviceMismatch); the link is released whenever open() fails. Blocks."""
        self.close()
        self._connect()
        try:
            self._start_session(self._handshake())
        except BaseException:
            self._disconnect()
            raise
        self._open = True

    def read(self, cycle_t_s: float) -> Sample:
        """Send READ and wait, until the exchange's deadline, for the SAMPLE that echoes it; the
        sample's time is the device's clock, so `cycle_t_s` is not used. Raises HalTimeout,
        HalCorruptFrame or SequenceGap (transient), or the HalError that the device's status
        bits say (docs/serial-protocol.md, Status bits)."""
        if not self._open:
            raise HalDisconnected(f"{self.label}: read() on a closed device")
        seq = (self._read_seq + 1) % SEQ_MODULUS
        self._read_seq = seq
        deadline_ns = time.monotonic_ns() + self._timeout_ns
        self._send(ReadRequest(seq))
        return self._to_sample(self._await_sample(seq, deadline_ns))

    def write(self, volts: float) -> None:
        """Send COMMAND with the DAC code of `volts` and return: the next sample says whether the
        device applied it. HalOutOfRange outside the DAC's range; never waits for the device."""
        if not self._open:
            raise HalDisconnected(f"{self.label}: write() on a closed device")
        if not self._lo <= volts <= self._hi:  # also refuses NaN
            raise HalOutOfRange(f"{self.label}: {volts!r} V outside the DAC range [{self._lo}, {self._hi}] V")
        seq = (self._output_seq + 1) % SEQ_MODULUS
        self._send(Command(seq, self._scaling.dac_code(volts)))  # type: ignore[union-attr]
        self._output_seq = seq
        self._driving = True

    def safe(self) -> None:
        """Send SAFE. Never raises: if the frame cannot go, the device's watchdog makes the
        output safe."""
        if not self._open:
            return
        seq = (self._output_seq + 1) % SEQ_MODULUS
        try:
            self._send(Safe(seq))
        except Exception:  # never raises: if this frame is lost, the device's watchdog makes it safe
            return
        self._output_seq = seq
        self._driving = False

    def close(self) -> None:
        """Send SAFE and release the link. Never raises; idempotent."""
        if self._open:
            self.safe()
            self._open = False
            self._disconnect()

    # -- the handshake ---------------------------------------------------------------------------

    def _handshake(self) -> HelloReply:
        self._flush()
        hello = Hello(PROTOCOL_VERSION, self._watchdog_ms)
        give_up_ns = time.monotonic_ns() + round(self.config.open_timeout_s * 1e9)
        while True:
            now_ns = time.monotonic_ns()
            if now_ns >= give_up_ns:
                raise HalTimeout(
                    f"{self.label}: no handshake reply within {self.config.open_timeout_s:g} s "
                    "(is the device powered, and on this port or bus?)"
                )
            self._send(hello)
            retry_ns = min(give_up_ns, now_ns + round(HELLO_RETRY_S * 1e9))
            message = self._next_message(retry_ns)
            while message is not None and not isinstance(message, HelloReply):
                message = self._next_message(retry_ns)
            if message is not None:
                return message

    def _start_session(self, reply: HelloReply) -> None:
        problems = facts_problems(self.config, reply, self._watchdog_ms)
        if problems:
            raise DeviceMismatch(f"{self.label}: refusing the device: " + "; ".join(problems))
        facts = reply.facts
        self.device_facts = facts
        self._scaling = Scaling(facts)
        self._counts = Unwrapper(facts.encoder_bits)
        self._counts.reset(reply.counts, 0 if self.config.zero_at_open else self._counts.signed(reply.counts))
        self._clock_us.reset(reply.t_us, reply.t_us)
        self._read_seq = 0
        self._output_seq = 0
        self._driving = False

    # -- one exchange ----------------------------------------------------------------------------

    def _await_sample(self, seq: int, deadline_ns: int) -> SampleReply:
        while True:
            message = self._next_message(deadline_ns)
            if message is None:
                raise HalTimeout(
                    f"{self.label}: no sample for read {seq} within {self._timeout_ns / 1e6:g} ms"
                )
            if not isinstance(message, SampleReply):
                continue  # e.g. a handshake reply repeated by a retry: not an answer to this read
            behind = (seq - message.seq) % SEQ_MODULUS
            if behind == 0:
                return message
            if behind >= SEQ_MODULUS // 2:
                raise SequenceGap(f"{self.label}: sample for read {message.seq} while waiting for read {seq}")
            self.late_samples += 1  # the answer to a read that already timed out: the board is alive

    def _to_sample(self, reply: SampleReply) -> Sample:
        status = reply.status
        if status & _ERROR_BITS:
            raise self._device_error(status)
        if reply.command_seq != self._output_seq:
            sent = self._output_seq
            self._output_seq = reply.command_seq  # count on from what the device has: the lost one never arrived
            raise SequenceGap(
                f"{self.label}: the device applied output frame {reply.command_seq} last, the host "
                f"sent {sent}: an output frame was lost"
            )
        if self._driving and status & DEV_OUTPUT_SAFE:
            raise HalWriteError(f"{self.label}: the device holds its output safe although commanded")
        scaling = self._scaling
        flags = 0
        if status & DEV_OUTPUT_SAFE:
            flags |= STATUS_DEVICE_SAFE
        if status & DEV_ACCEL_SATURATED:
            flags |= STATUS_ACCEL_SATURATED
        if status & DEV_ENCODER_FAULT:
            flags |= STATUS_ENCODER_FAULT
        return Sample(
            self._clock_us.update(reply.t_us) * 1e-6,
            scaling.angle_rad(self._counts.update(reply.counts)),  # type: ignore[union-attr]
            scaling.accel_mps2(reply.accel_code),  # type: ignore[union-attr]
            flags,
        )

    def _device_error(self, status: int) -> HalError:
        name = self.label
        if status & DEV_NOT_CONFIGURED:
            return HalDisconnected(f"{name}: the device reports no handshake since power-up: it was reset")
        if status & DEV_WATCHDOG_TRIPPED:
            return WatchdogTripped(
                f"{name}: the device's watchdog made its output safe: no output frame within {self._watchdog_ms} ms"
            )
        if status & DEV_DAC_FAULT:
            return HalWriteError(f"{name}: the device reports a DAC fault")
        return HalCorruptFrame(f"{name}: the device rejected a damaged or unknown frame from the host")
