"""The firmware of an emulated DAQ board, whatever its link: it answers the messages of
ufmd.protocol.messages from the simulated rig (hal_sim.simhal: the same ARX plant, flexible mode,
disturbance, DAC and sensors as `ufmd run --sim`), and keeps the device-side watchdog.

The rig's clock is either the wall clock ("wall": the plant runs on in real time, as the real
arm does, for standalone use) or the exchange ("lockstep": the plant advances one model sample
per read request, so a daemon in virtual time sees exactly the simulated rig's trajectory).
The watchdog always runs on the wall clock: it exists for a host that stopped talking.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Literal

from hal_sim.simhal import SimHal, SimRigConfig
from ufmd.hal import STATUS_ACCEL_SATURATED, STATUS_ENCODER_FAULT, HalTimeout
from ufmd.protocol.facts import (
    ACCEL_CODE_MAX,
    ACCEL_CODE_MIN,
    DEV_ACCEL_SATURATED,
    DEV_DAC_FAULT,
    DEV_ENCODER_FAULT,
    DEV_NOT_CONFIGURED,
    DEV_OUTPUT_SAFE,
    DEV_RX_ERROR,
    DEV_WATCHDOG_TRIPPED,
    PROTOCOL_VERSION,
    DeviceFacts,
    dac_problems,
)
from ufmd.protocol.messages import SEQ_MODULUS, Command, Hello, HelloReply, Message, ReadRequest, SampleReply, Safe
from ufmd.protocol.scaling import Scaling

DeviceClock = Literal["wall", "lockstep"]
_US_MASK = 0xFFFFFFFF


@dataclass(frozen=True)
class DeviceConfig:
    """An emulated board: the rig it is wired to, and its own properties."""

    rig: SimRigConfig = field(default_factory=SimRigConfig)
    period_s: float = 0.01  # the rig's model period (in lockstep, one model sample per read)
    clock: DeviceClock = "wall"
    encoder_bits: int = 16  # the width of the board's counter (a 16-bit timer in encoder mode)
    encoder_start_count: int = 0  # the counter at power-up (set near 2**bits to see it wrap)

    def __post_init__(self) -> None:
        if self.clock not in ("wall", "lockstep"):
            raise ValueError(f"clock = {self.clock!r}: expected 'wall' or 'lockstep'")
        if not (math.isfinite(self.period_s) and 1e-5 <= self.period_s <= 1.0):
            raise ValueError(f"period_s = {self.period_s!r}: expected 1e-5 .. 1.0 s")
        if not 2 <= self.encoder_bits <= 32:
            raise ValueError(f"encoder_bits = {self.encoder_bits}: expected 2..32")
        if not 0 <= self.encoder_start_count < 2**self.encoder_bits:
            raise ValueError(f"encoder_start_count = {self.encoder_start_count}: expected 0 .. 2**encoder_bits - 1")
        problems = dac_problems(self.rig.dac_bits, self.rig.dac_range_volts)
        if problems:
            raise ValueError("rig: " + "; ".join(problems))

    def facts(self) -> DeviceFacts:
        """What the board says of itself in its handshake: its rig's hardware, safe at 0 V."""
        rig = self.rig
        lo, hi = rig.dac_range_volts
        partial = DeviceFacts(
            encoder_counts_per_rev=rig.encoder_counts_per_rev,
            encoder_bits=self.encoder_bits,
            dac_bits=rig.dac_bits,
            dac_min_mv=round(lo * 1000),
            dac_max_mv=round(hi * 1000),
            dac_safe_code=0,
            accel_full_scale_mm_s2=round(rig.accel_range_mps2 * 1000),
        )
        safe_code = Scaling(partial).dac_code(0.0) if lo <= 0.0 <= hi else 0  # 0 V: the motor stops
        return dataclasses.replace(partial, dac_safe_code=safe_code)


class EmulatedDaq:
    """Not thread-safe: one link thread calls `handle` and `poll_watchdog`; others only look."""

    def __init__(self, config: DeviceConfig, clock_s: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.facts = config.facts()
        self.scaling = Scaling(self.facts)
        self._clock_s = clock_s
        self._started_s = clock_s()
        self.rig = SimHal(config.rig, config.period_s)
        self.rig.open()
        self._rig_reads = 0
        self._counter_mask = (1 << config.encoder_bits) - 1
        self.power_up()
        self.reads = 0
        self.commands = 0
        self.safes = 0
        self.watchdog_trips = 0
        self.rejected_frames = 0

    def power_up(self) -> None:
        """The board's state at power-up (and after a power loss): unconfigured until a HELLO,
        its output safe; the rig it is wired to stays where it is."""
        self.rig.safe()
        self.configured = False
        self.watchdog_ms = 0
        self.last_output_seq = 0
        self.driving = False
        self._watchdog_deadline_s = math.inf
        self.tripped = False  # a watchdog trip holds the output safe until SAFE or HELLO
        self._latched = 0  # status bits reported once, in the next sample

    def _elapsed_s(self) -> float:
        return self._clock_s() - self._started_s

    def _rig_time_s(self) -> float:
        """The time the rig runs to at this read: one model sample per read in lockstep, else now."""
        if self.config.clock == "lockstep":
            return self._rig_reads * self.config.period_s
        return self._elapsed_s()

    @property
    def output_is_safe(self) -> bool:
        """The output is forced safe (what the OUTPUT_SAFE bit reports)."""
        return self.rig.output_is_safe

    @property
    def applied_volts(self) -> float:
        """What the motor sees now."""
        return self.rig.applied_volts

    # -- messages ----------------------------------------------------------------------------

    def handle(self, message: Message) -> Message | None:
        """Apply one message from the host; the reply to send, if any."""
        if isinstance(message, ReadRequest):
            return self._sample(message.seq)
        if isinstance(message, Command):
            self._command(message)
        elif isinstance(message, Safe):
            self._safe(message.seq)
        elif isinstance(message, Hello):
            return self._hello(message)
        else:
            self.reject_frame()  # a device → host message sent to the device
        return None

    def reject_frame(self) -> None:
        """A frame that failed its checks: dropped, and reported in the next sample."""
        self.rejected_frames += 1
        self._latched |= DEV_RX_ERROR

    def _hello(self, hello: Hello) -> HelloReply:
        self._go_safe()
        self.configured = hello.protocol_version == PROTOCOL_VERSION
        self.watchdog_ms = max(1, hello.watchdog_ms)
        self.last_output_seq = 0
        self.tripped = False
        self._latched = 0
        counts = self._counts(self.rig.hub_angle_rad)
        return HelloReply(PROTOCOL_VERSION, self.watchdog_ms, self.facts, counts, self._time_us(self._elapsed_s()))

    def _sample(self, seq: int) -> SampleReply | None:
        """OUTPUT_SAFE says the output was forced safe (power-up, HELLO, SAFE, the watchdog, a
        rejected COMMAND), not that it is at the safe code: a COMMAND of that code clears it.
        None (no reply) while the rig's injected read timeout lasts."""
        self.reads += 1
        if not self.configured:
            return SampleReply(seq, 0, DEV_NOT_CONFIGURED | DEV_OUTPUT_SAFE, 0, 0, 0)
        rig_time_s = self._rig_time_s()
        self._rig_reads += 1
        try:
            sample = self.rig.read(rig_time_s)
        except HalTimeout:  # it used to end the board's thread
            return None
        status = self._latched | (DEV_WATCHDOG_TRIPPED if self.tripped else 0)
        self._latched = 0
        if self.rig.output_is_safe:
            status |= DEV_OUTPUT_SAFE
        accel = sample.tip_accel_mps2
        accel_code = self.scaling.accel_code(accel) if math.isfinite(accel) else ACCEL_CODE_MAX
        if sample.status & STATUS_ACCEL_SATURATED or accel_code in (ACCEL_CODE_MIN, ACCEL_CODE_MAX):
            status |= DEV_ACCEL_SATURATED
        if sample.status & STATUS_ENCODER_FAULT:
            status |= DEV_ENCODER_FAULT
        t_s = sample.t_s if self.config.clock == "lockstep" else self._elapsed_s()
        return SampleReply(
            seq, self.last_output_seq, status, self._counts(sample.hub_angle_rad), accel_code, self._time_us(t_s)
        )

    def _command(self, command: Command) -> None:
        """Drive the DAC, or ignore the frame (unconfigured, or a watchdog trip not yet cleared:
        a stale command of a host that stalled must not drive again), or reject it (a code
        beyond the DAC's: RX_ERROR, output safe), or fail to apply it (the rig's injected DAC
        failure: DAC_FAULT, output safe). Only an applied frame advances command_seq."""
        if not self.configured or self.tripped:
            return
        if not 0 <= command.dac_code <= self.scaling.dac_max_code:
            self.reject_frame()
            self._go_safe()
            return
        if self.rig.faults.dac_fails:  # the rig's write would raise: the board reports it instead
            self._latched |= DEV_DAC_FAULT
            self._go_safe()
            return
        self.rig.write(self.scaling.dac_volts(command.dac_code))
        self.commands += 1
        self.last_output_seq = command.seq % SEQ_MODULUS
        self.driving = True
        self._watchdog_deadline_s = self._clock_s() + self.watchdog_ms / 1000.0

    def _safe(self, seq: int) -> None:
        if not self.configured:
            return
        self._go_safe()
        self.tripped = False
        self.safes += 1
        self.last_output_seq = seq % SEQ_MODULUS

    def _go_safe(self) -> None:
        self.rig.safe()
        self.driving = False
        self._watchdog_deadline_s = math.inf

    # -- the watchdog ------------------------------------------------------------------------

    def poll_watchdog(self) -> float:
        """Make the output safe if the host is late; the seconds until it would be (inf when safe)."""
        remaining_s = self._watchdog_deadline_s - self._clock_s()
        if remaining_s > 0:
            return remaining_s
        self._go_safe()
        self.watchdog_trips += 1
        self.tripped = True
        return math.inf

    # -- sensors -----------------------------------------------------------------------------

    def _counts(self, hub_angle_rad: float) -> int:
        return (self.config.encoder_start_count + self.scaling.counts(hub_angle_rad)) & self._counter_mask

    @staticmethod
    def _time_us(t_s: float) -> int:
        return round(t_s * 1e6) & _US_MASK
