"""The composition root: configuration → HAL → PID, supervisor, reference → loop → bus process
and store; signals; status lines; shutdown with the output safe. The only module that knows
every part. Virtual-time runs (simulation, soak) leave the bus and the state directory alone.

The daemon lives on through faults: a fault latches, the output stays safe and the operator can
see it and reset it (ufmd cmd reset). Only `cmd stop`, SIGTERM or SIGINT end a real-time run (or
`--duration`). How the run ended is recorded in the state directory, and a start after anything
but a clean end comes up IDLE whatever `autostart` says.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ufmd import __version__, metrics
from ufmd import config as config_mod
from ufmd.bus_link import BusLink, BusProcess, loop_status
from ufmd.columns import fit, signed, width_of, wrap
from ufmd.config import Config, ConfigError, backend_config
from ufmd.excitation import ExperimentJudge
from ufmd.hal import STATUS_DEVICE_SAFE, Hal, HalError, backend_class
from ufmd.inbox import Inbox, SetExperiment
from ufmd.loop import ControlLoop, LoopStats, RealClock, Timebase, VirtualClock
from ufmd.notify import Heartbeat, Notifier, watchdog_interval_s
from ufmd.pid import Pid, PidGains
from ufmd.recordings import RunRecordings
from ufmd.run_files import RUNS_DIR, column_facts
from ufmd.rt import ControlThread, RtReport, lock_main_heap
from ufmd.safety import State, Supervisor
from ufmd.store import IoWorker, LastEnd, LoadedGains, Recorder, StateDirInUse, StateStore, io_error_text
from ufmd.telemetry import SharedRing, TelemetryRing

log = logging.getLogger("ufmd")

EXIT_OK = 0
EXIT_FAULT = 1
BUS_RESTART_EVERY_S = 5.0  # how often a bus process that died is started again
REQUESTS_EVERY_S = 0.05  # how soon the main thread serves a recording request (its status line: once an interval)
CONTROL_JOIN_S = 5.0  # how long the end waits for the control thread to leave its cycle
#: Without a state directory nothing says how the last run ended: never start by itself.
NOT_RECORDED = LastEnd(False, "no state directory ([daemon] state_dir), so nothing records how the last run ended")


@dataclass(frozen=True)
class RunOptions:
    duration_s: float | None = None
    virtual_time: bool = False
    gains_from: str = ""  # the options that gave the gains (--gains FILE, --kp...); "": configured or persisted
    record_path: Path | None = None  # the run's telemetry, as CSV
    autostart: bool = False  # arm and start at once (as [daemon] autostart, after a clean last end only)
    #: Called with the running system on the main thread at each status interval and once after
    #: the loop ended, in a real-time run (ufmd soak's checks and fault injection).
    watch: Callable[[System], None] | None = None


@dataclass
class System:
    config: Config
    hal: Hal
    loop: ControlLoop
    clock: RealClock | VirtualClock
    shared_ring: SharedRing | None = None  # the telemetry ring in shared memory, for the bus process
    rt_report: RtReport = RtReport(())  # what the control thread's real-time set-up obtained


def build_system(config: Config, virtual_time: bool, shared_ring: bool = False) -> System:
    period_s = config.loop.period_s
    hal_cls = backend_class(config.hal.backend)
    hal = hal_cls.from_config(backend_config(config), period_s=period_s)
    dac_lo, dac_hi = hal.info.dac_range_volts
    if not (dac_lo <= config.pid.output_min_volts and config.pid.output_max_volts <= dac_hi):
        raise ConfigError(
            f"{config.source}: [pid] output limits [{config.pid.output_min_volts}, "
            f"{config.pid.output_max_volts}] V exceed the DAC range [{dac_lo}, {dac_hi}] V"
        )
    shared = SharedRing(config.loop.telemetry_capacity) if shared_ring else None
    loop = ControlLoop(
        hal=hal,
        pid=Pid(config.gains, config.pid, period_s),
        reference=config.reference.build(),
        supervisor=Supervisor(config.safety, hal.info, period_s),
        period_s=period_s,
        timebase=Timebase(),
        telemetry=shared.ring if shared else TelemetryRing(config.loop.telemetry_capacity),
        stats=LoopStats(),
        inbox=Inbox(),
        overrun_policy=config.loop.overrun_policy,
    )
    if config.experiment.kind != "none":
        _install_experiment(config, loop)
    return System(config, hal, loop, VirtualClock() if virtual_time else RealClock(), shared)


def _install_experiment(config: Config, loop: ControlLoop) -> None:
    """The configured experiment ([experiment], `ufmd run --experiment`), judged as a request is,
    from rest at 0 rad (the encoder's zero is where the arm stands at start-up): refused with the
    reason, it ends the start-up."""
    refused = ExperimentJudge(config)(config.experiment, 0.0)
    if refused is None:
        reply = loop.inbox.put(SetExperiment(config.experiment))
        loop.apply_inbox()
        refused = None if reply.ok else reply.detail
    if refused is not None:
        raise ConfigError(f"refused at start-up: {refused}")


class StopRequest:
    """The signal handlers' target: the event the loop and the start-up watch, and the signal
    that set it first (0 while none did)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum = 0

    def __call__(self, signum: int, frame: object) -> None:
        self.signum = self.signum or signum
        self.event.set()

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def run(config: Config, options: RunOptions, out: TextIO = sys.stdout) -> int:
    stop = StopRequest()
    previous = {s: signal.signal(s, stop) for s in StopRequest.SIGNALS}
    try:
        if options.virtual_time:
            return _run_virtual(config, options, stop, out)
        return _run_real_time(config, options, stop, out)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run_virtual(config: Config, options: RunOptions, stop: StopRequest, out: TextIO) -> int:
    """A simulation: as fast as the code goes, started at once (no operator can arm it), ended
    by a fault (no operator can reset it), with no bus and no state directory. A signal
    interrupts it: its recording is not written, the exit status says which signal."""
    system = build_system(config, virtual_time=True)
    loop = system.loop
    recorder = Recorder(options.record_path, loop.telemetry) if options.record_path else None
    system.hal.open()
    try:
        loop.arm_and_start()
        _print_header(system, options, _starting_gains(config, None, options), None, "", out)
        loop.run(system.clock, lambda: stop.event.is_set() or loop.supervisor.state is State.FAULT,
                 _max_cycles(config, options), in_slack=recorder.drain_when_half_full if recorder else None)
        _drain_events(loop)
        system.hal.safe()
        confirmation = confirm_safe(system.hal, loop.hal_lost, loop.cycle_index * loop.period_s)
    finally:
        system.hal.close()
    if stop.signum:
        if recorder is not None:
            recorder.discard()
        print(f"ufmd: {stop.name} at t = {loop.timebase.now_s:.2f} s of the simulation: "
              f"interrupted{', nothing recorded' if recorder else ''}", file=out)
        return stop.exit_status
    return _finish(system, recorder, confirmation, out)


def _run_real_time(config: Config, options: RunOptions, stop: StopRequest, out: TextIO) -> int:
    config_mod.check_on_this_machine(config)
    store = _state_store(config)
    last_end = store.last_end() if store else NOT_RECORDED
    starting = _starting_gains(config, store, options)
    configured_gains = config.gains
    config = dataclasses.replace(config, gains=starting.gains or config.gains)
    with_bus = config.bus.enabled
    system = build_system(config, virtual_time=False, shared_ring=with_bus)
    loop = system.loop
    recorder = Recorder(options.record_path, loop.telemetry) if options.record_path else None
    io = IoWorker(store) if store is not None else None
    recordings = (RunRecordings(store.state_dir / RUNS_DIR, loop.telemetry, functools.partial(run_metadata, system))
                  if store is not None else None)
    notifier = Notifier.from_environ()
    bus = link = control = None
    started = False
    error = ""
    try:
        system.hal.open()
        log.info("heap of the main thread: %s", lock_main_heap(config.rt))
        if store is not None:
            store.record_start()
            started = True
        if io is not None:
            io.start()
        if with_bus:
            try:
                bus, link = start_bus(system, store, io, status_snapshot(system, io, last_end, 1),
                                      configured_gains, starting.origin, recordings)
            except ConfigError:
                if not stop.event.is_set():
                    raise  # else the signal reached the bus process too, as it was starting
        if stop.event.is_set():  # a signal during the start-up: tear down what is up, run nothing
            return _ended_in_start_up(system, stop, out)
        _start_or_stay_idle(loop, options.autostart or config.daemon.autostart, last_end)
        _print_header(system, options, starting, store, bus.where if bus else "", out)
        control = _start_control(system, stop.event, _max_cycles(config, options))
        # Every part is up: the HAL open, the bus serving, the loop running under its real-time
        # set-up: only now READY=1.
        notifier.ready(_notify_status(loop, system.rt_report))
        housekeeping = _Housekeeping(system, bus, link, recorder, io, last_end, recordings, options.watch)
        _supervise(system, control, notifier, out, housekeeping)
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        # The control thread leaves first: only then is the device this thread's to make safe.
        stop.event.set()
        if control is not None:
            control.join(CONTROL_JOIN_S)
            if control.error is not None and not error:
                error = f"the control loop failed: {type(control.error).__name__}: {control.error}"
        notifier.stopping()
        if not loop.hal_lost:
            system.hal.safe()
        confirmation = confirm_safe(system.hal, loop.hal_lost, loop.cycle_index * loop.period_s)
        if started:  # before the slower teardown, so that a kill during it cannot say otherwise
            _record_end(store, loop.supervisor.fault_reason, error)  # type: ignore[arg-type]
        if recordings is not None:
            recordings.close(_how_it_ended(loop.supervisor.fault_reason, error))
        if link is not None:
            link.close()
        if bus is not None:
            bus.stop()
        if io is not None:
            io.close()
        system.hal.close()
        notifier.close()
        if system.shared_ring is not None:
            system.shared_ring.close()
    return _finish(system, recorder, confirmation, out, error)


def _ended_in_start_up(system: System, stop: StopRequest, out: TextIO) -> int:
    """One line for a signal that came before the loop ran, once the output is safe (the
    caller's teardown then closes the rest)."""
    if not system.loop.hal_lost:
        system.hal.safe()
    confirmation = confirm_safe(system.hal, system.loop.hal_lost, system.loop.cycle_index * system.loop.period_s)
    print(f"ufmd: {stop.name} before the loop started; nothing was run, {confirmation}", file=out, flush=True)
    return stop.exit_status


def _how_it_ended(fault_reason: str, error: str) -> str:
    """A recording's end when the daemon's end ends it."""
    if error:
        return f"the daemon ended with an error: {error}"
    if fault_reason:
        return f"the daemon stopped in FAULT: {fault_reason}"
    return "the daemon stopped"


def _record_end(store: StateStore, fault_reason: str, error: str) -> None:
    """How the run ended, for the next start; a state directory that cannot be written (full, or
    made read-only) leaves it saying "running", so that the next start stays IDLE."""
    try:
        if error:
            store.record_end("with an error", error)
        elif fault_reason:
            store.record_end("in FAULT", fault_reason)
        else:
            store.record_end("clean")
    except OSError as exc:
        log.error("how the run ended was not recorded: %s", io_error_text(exc))


def _max_cycles(config: Config, options: RunOptions) -> int | None:
    return round(options.duration_s / config.loop.period_s) if options.duration_s else None


def _finish(system: System, recorder: Recorder | None, confirmation: str, out: TextIO, error: str = "") -> int:
    _print_summary(system, out)
    if recorder is not None:
        _record(system, recorder, out)
    print(f"ufmd: stopped, {confirmation}", file=out)
    reason = system.loop.supervisor.fault_reason
    if reason:
        print(f"FAULT: {reason}", file=out)
    if error:
        print(f"ERROR: {error}", file=out)
    return EXIT_FAULT if reason or error else EXIT_OK


def _state_store(config: Config) -> StateStore | None:
    if not config.daemon.state_dir:
        return None
    store = StateStore(Path(config.daemon.state_dir))
    try:
        store.prepare()
    except StateDirInUse as exc:
        raise ConfigError(str(exc)) from None
    except OSError as exc:
        raise ConfigError(f"state directory {config.daemon.state_dir}: {exc.strerror} ([daemon] state_dir, or "
                          "--state-dir): name a folder this user may write, e.g. --state-dir .ufmd/state") from None
    return store


@dataclass(frozen=True)
class _StartingGains:
    origin: str  # where the gains came from: the header's words, the bus's `gains_origin`
    gains: PidGains | None = None  # the persisted gains, used instead of the configured; None: the configured
    kept_in: str = ""  # the file the persisted gains came from


def _configured(config: Config) -> str:
    return f"configured ({'built-in defaults' if config.source == '<defaults>' else config.source})"


def _starting_gains(config: Config, store: StateStore | None, options: RunOptions) -> _StartingGains:
    """The gains of the command line; else those the last accepted request saved, if the file is
    usable; else the configured ones."""
    if options.gains_from:
        return _StartingGains(f"from {options.gains_from}")
    if store is None:
        return _StartingGains(_configured(config))
    loaded = store.load_gains(config.gain_bounds)
    if loaded.problem:
        log.error("%s; using the configured gains %s", loaded.problem, config.gains)
    return _StartingGains(_origin(config, loaded), loaded.gains, str(store.gains_path) if loaded.gains else "")


def _origin(config: Config, loaded: LoadedGains) -> str:
    """Where the active gains came from, when the state directory holds `loaded`."""
    return f"persisted: {loaded.origin}" if loaded.gains is not None else _configured(config)


def _start_or_stay_idle(loop: ControlLoop, autostart: bool, last_end: LastEnd) -> None:
    if not autostart:
        log.info("IDLE: the arm moves once an operator arms and starts it (ufmd cmd arm, then ufmd cmd start)")
    elif not last_end.clean:
        log.warning("IDLE, not starting by itself: %s; arm and start it once it is safe to", last_end.text)
    else:
        loop.arm_and_start()


def start_bus(
    system: System, store: StateStore | None, io: IoWorker | None, status: dict[str, Any] | None = None,
    configured: PidGains | None = None, gains_origin: str = "", recordings: RunRecordings | None = None,
) -> tuple[BusProcess, BusLink]:
    """Start the bus process on the system's shared ring (with `status`, the daemon's first status
    snapshot; `configured`, the gains `ufmd gains reset` returns to, if not the active ones;
    where the active ones came from; and who serves `cmd record`), and make its link the loop's
    slack task."""
    config = system.config
    link = bus_link(system, io, recordings)
    setup = {
        "config": config_mod.to_data(config), "source": config.source,
        "state_dir": config.daemon.state_dir if store is not None else "",
        "predict": config.daemon.predict_gains,
        "configured_gains": dataclasses.asdict(configured or config.gains),
        "gains_origin": gains_origin or _configured(config),
        "status": status or status_snapshot(system, io, NOT_RECORDED, 1),
    }
    bus = BusProcess(setup, system.shared_ring, store.lock_fd if store is not None else -1)  # type: ignore[arg-type]
    link.attach(bus.start())
    return bus, link


def bus_link(system: System, io: IoWorker | None, recordings: RunRecordings | None = None) -> BusLink:
    """The loop's end of the bus, made its slack task; attached to a bus process by `start_bus`,
    or to an in-process peer by a virtual-time soak (ufmd.soak)."""
    link = BusLink(system.loop, system.config.bus.requests_per_cycle, io.save_gains if io is not None else None,
                   recordings.submit if recordings is not None else None)
    system.loop.slack = link.poll
    return link


def run_metadata(system: System) -> dict[str, Any]:
    """What a recorded run is (ufmd.recordings): taken at its start and again at its end."""
    config, loop, hal = system.config, system.loop, system.hal
    model = getattr(hal, "model", None)
    digest = hashlib.sha256(json.dumps(config_mod.to_data(config), sort_keys=True).encode()).hexdigest()
    return {
        "ufmd_version": __version__, "rig": hal.info.name, "rig_id": config.bus.rig_id,
        "ts_s": loop.period_s, **column_facts(),
        "gains": dataclasses.asdict(loop.pid.gains), "gains_revision": loop.gains_revision,
        "gain_bounds": dataclasses.asdict(config.gain_bounds),
        "model": model.name if model is not None else "", "config_source": config.source,
        "config_sha256": digest, "reference": loop.reference.name,
        "experiment": loop.excitation.describe() if loop.excitation is not None else "",
        "output_limits_volts": [config.pid.output_min_volts, config.pid.output_max_volts],
        "dac_range_volts": list(hal.info.dac_range_volts), "state": loop.supervisor.state.name,
        "fault": loop.supervisor.fault_reason,
    }


def status_snapshot(system: System, io: IoWorker | None, last_end: LastEnd, bus_starts: int) -> dict[str, Any]:
    """The control process's part of the status message (the bus adds its own)."""
    return {
        **loop_status(system.loop),
        "io": {"refused": io.refused if io else 0, "failures": io.failures if io else 0},
        "rt": system.rt_report.short(),
        "last_end": last_end.text,
        "bus_starts": bus_starts,
    }


def confirm_safe(hal: Hal, lost: bool, cycle_t_s: float) -> str:
    """What the final line may claim: safe only as far as the device confirms it (in a read at
    the cycle time `cycle_t_s`), else which backstop holds the output."""
    info = hal.info
    backstop = (
        f"; the device's own watchdog makes it safe {info.watchdog_s * 1e3:g} ms after the last frame"
        if info.watchdog_s else "; nothing else holds it safe"
    )
    if lost:
        return f"output NOT confirmed safe: the device is disconnected{backstop}"
    try:
        sample = hal.read(cycle_t_s)
    except HalError as exc:
        return f"output NOT confirmed safe: {type(exc).__name__}: {exc}{backstop}"
    if sample.status & STATUS_DEVICE_SAFE:
        return f"output safe ({info.safe_volts:g} V, confirmed by the {info.name} device)"
    return f"output NOT confirmed safe: the device does not report it{backstop}"


def _start_control(system: System, stop: threading.Event, max_cycles: int | None) -> ControlThread:
    """The control thread, running once its real-time set-up is applied (and logged)."""
    control = ControlThread(system.loop, system.clock, system.config.rt, stop.is_set, max_cycles)
    system.rt_report = control.start()
    log.info("%s", system.rt_report.summary())
    return control


@dataclass
class _Housekeeping:
    """What the main thread looks after once a period of the status line: the bus process,
    the recordings, the status snapshot; and, more often, the recording requests."""

    system: System
    bus: BusProcess | None
    link: BusLink | None
    recorder: Recorder | None
    io: IoWorker | None
    last_end: LastEnd
    recordings: RunRecordings | None = None
    watch: Callable[[System], None] | None = None
    _bus_restart_at: float = 0.0

    def __call__(self) -> None:
        self.serve_requests()
        if self.recorder is not None:
            self.recorder.drain()
        if self.recordings is not None:
            self.recordings.drain()
        if self.bus is not None and self.link is not None:
            if not self.bus.alive():
                self._restart_bus()
            self.link.send_status(self.snapshot())
        if self.watch is not None:
            self.watch(self.system)

    def serve_requests(self) -> None:
        if self.recordings is not None:
            self.recordings.serve()

    def snapshot(self) -> dict[str, Any]:
        snapshot = status_snapshot(self.system, self.io, self.last_end, self.bus.starts if self.bus else 0)
        if self.recordings is not None:
            snapshot["recording"] = self.recordings.status()
        return snapshot

    def _restart_bus(self) -> None:
        now = time.monotonic()
        if now < self._bus_restart_at:
            return
        self._bus_restart_at = now + BUS_RESTART_EVERY_S
        assert self.bus is not None and self.link is not None
        log.error("the bus process exited (status %s); starting it again", self.bus.proc.returncode if self.bus.proc else "?")
        self.link.attach(None)
        self.bus.setup["status"] = self.snapshot()
        if self.io is not None:  # what the state directory says now, not what it said at start-up
            config = self.system.config
            self.bus.setup["gains_origin"] = _origin(config, self.io.store.load_gains(config.gain_bounds))
        try:
            self.link.attach(self.bus.start())
        except ConfigError as exc:
            log.error("the bus did not come back: %s", exc)


def _supervise(system: System, control: ControlThread, notifier: Notifier, out: TextIO, housekeeping: _Housekeeping) -> None:
    """Status lines, housekeeping and the systemd heartbeat until the control thread ends."""
    loop = system.loop
    interval = system.config.daemon.status_interval_s
    per_status = max(1, round(interval / loop.period_s))
    watchdog_s = watchdog_interval_s(os.environ, os.getpid())
    status = functools.partial(_notify_status, loop, system.rt_report)
    with Heartbeat(notifier, lambda: loop.stats.cycles, status, watchdog_s or interval, watchdog_s is not None):
        housekeeping()
        next_status_s = time.monotonic() + interval
        while not control.done.wait(min(interval, REQUESTS_EVERY_S)):
            housekeeping.serve_requests()
            if time.monotonic() < next_status_s:
                continue
            next_status_s = max(next_status_s + interval, time.monotonic())
            _drain_events(loop)
            housekeeping()
            print(_status_line(loop, per_status, width_of(out)), file=out, flush=True)
    control.join()
    _drain_events(loop)
    housekeeping()


def _notify_status(loop: ControlLoop, report: RtReport) -> str:
    s = loop.stats
    fault = f" ({loop.supervisor.fault_reason})" if loop.supervisor.fault_reason else ""
    return (f"{loop.supervisor.state.name}{fault}, {s.cycles} cycles, {s.overruns} overruns, "
            f"{loop.supervisor.misses} misses, {report.short()}")


def _drain_events(loop: ControlLoop) -> None:
    events, dropped = loop.events.take()
    for event in events:
        level = logging.ERROR if event.kind == "fault" else logging.INFO
        log.log(level, "cycle %d: %s: %s", event.cycle, event.kind, event.text)
    if dropped:
        log.warning("%d loop event(s) not logged: the main thread fell behind and the queue of %d was full "
                    "(status, telemetry and the audit have what they said)", dropped, loop.events.capacity)


def _status_line(loop: ControlLoop, window: int, width: int | None) -> str:
    """The status line, without the fields that do not fit `width` (the least useful first)."""
    stats = loop.stats
    p = stats.percentiles_us(window)
    return fit([
        (0, f"t={loop.timebase.now_s:8.2f} s"), (0, f"{loop.supervisor.state.name:<8}"),
        (0, f"r={signed(loop.last_r, 3, 6)}"), (0, f"y={signed(loop.last_y, 4, 7)} rad"),
        (0, f"u={signed(loop.last_u, 3, 6)} V"),
        (2, f"wake p99={p.get('wake_p99_us', math.nan):7.1f} us"),
        (3, f"compute p99={p.get('compute_p99_us', math.nan):6.1f} us"),
        (1, f"overruns={stats.overruns}"), (1, f"misses={loop.supervisor.misses}"),
    ], width)


def _print_header(
    system: System, options: RunOptions, gains: _StartingGains, store: StateStore | None, bus_where: str, out: TextIO,
) -> None:
    """What runs, with which gains from where, what it keeps where, and how to talk to it."""
    cfg = system.config
    hal = system.hal
    model = getattr(hal, "model", None)
    mode = "virtual time" if options.virtual_time else "real time"
    g = cfg.gains
    lines = [f"{hal.info.name} rig, period {cfg.loop.period_s * 1e3:g} ms ({mode}), "
             f"reference {system.loop.reference.name}"]
    if system.loop.excitation is not None:
        lines.append(f"experiment {system.loop.excitation.describe()}")
    if model is not None:
        lines.append(f"model {model.name} ({model.stability_text()})")
    lines.append(f"gains Kp={g.kp:g} Ki={g.ki:g} Kd={g.kd:g}, {gains.origin}")
    if gains.gains is not None:
        lines.append(f"  (from {gains.kept_in}; ufmd gains reset returns to the configured ones)")
    if store is not None:
        lines.append(f"state in {store.state_dir}: gains, audit log, how the run ended")
    if options.record_path is not None:
        lines.append(f"recording to {options.record_path} (written at the end)")
    if bus_where:
        lines.append(f"Zenoh on {bus_where}, keys {cfg.bus.key_prefix}/**")
    if not options.virtual_time:
        state = system.loop.supervisor.state.name
        hint = "" if state == "RUNNING" else " (ufmd cmd arm, then ufmd cmd start)"
        lines.append(f"{state}{hint}; Ctrl-C, SIGTERM or ufmd cmd stop ends it")
    for line in lines:
        print(f"ufmd: {line}", file=out, flush=True)


def _record(system: System, recorder: Recorder, out: TextIO) -> None:
    g = system.loop.pid.gains
    experiment = system.config.experiment
    played = f", experiment {experiment.describe()}" if experiment.kind != "none" else ""
    rows, lost = recorder.finish(f"gains Kp={g.kp:g} Ki={g.ki:g} Kd={g.kd:g}{played}")
    note = f" ({lost} lost: the ring filled between two drains; raise [loop] telemetry_capacity)" if lost else ""
    print(f"ufmd: {rows} samples recorded to {recorder.path}{note}", file=out)


def _print_summary(system: System, out: TextIO) -> None:
    loop = system.loop
    telemetry = loop.telemetry
    record = telemetry.since(0)
    # tracking: the cycles with a reference (an open-loop experiment has none)
    running = (metrics.last_running_stretch(record["state"] == State.RUNNING) & (record["missed"] == 0)
               & np.isfinite(record["r_rad"]))
    if np.count_nonzero(running) > 1:
        t = record["t_s"][running]
        t = t - t[0]
        horizon = float(t[-1]) + loop.period_s
        summary = metrics.tracking_summary(t, record["r_rad"][running], record["y_rad"][running], loop.reference.segments(horizon))
        print(metrics.format_summary(summary), file=out)
        if telemetry.seq > telemetry.capacity:
            print(f"(tracking over the last {telemetry.capacity} cycles, what the telemetry ring holds)", file=out)
    s = loop.stats
    sup = loop.supervisor
    p = s.percentiles_us()
    width = width_of(out)
    print(wrap(
        f"loop: {s.cycles} cycles, {s.overruns} overruns, {s.missed_periods} missed periods, "
        f"{sup.late_wakes} late wakes, {sup.misses} cycles without a sample ({sup.late_samples} answered late), {sup.fault_count} faults; "
        f"compute p50 {p.get('compute_p50_us', math.nan):.1f} us, p99 {p.get('compute_p99_us', math.nan):.1f} us; "
        f"wake p50 {p.get('wake_p50_us', math.nan):.1f} us, p99 {p.get('wake_p99_us', math.nan):.1f} us, "
        f"max {p.get('wake_max_us', math.nan):.1f} us", width),
        file=out,
    )
    if system.rt_report.steps:
        print(wrap(system.rt_report.summary(), width), file=out)
