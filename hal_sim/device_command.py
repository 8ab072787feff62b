"""`ufmd sim-device serial|can`: an emulated DAQ board run standalone, so that the daemon can be
started against it as against the real hardware (docs/serial-protocol.md, docs/can-protocol.md).

The serial board appears on a pseudo-terminal whose path it prints (and, with --link, behind a
stable symlink for the configuration's `port`). The CAN node joins a python-can bus; with the
`virtual` interface, the only one on a machine without CAN hardware or vcan, that bus reaches
this process alone, so a daemon in another process cannot see it: standalone CAN then means
the node runs and can be inspected, and a daemon reaches it only through a real interface
(`--interface socketcan --channel vcan0`, or an adapter's python-can interface).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ufmd.options import positive_number

#: How often the command looks whether the device's thread is still well.
_CHECK_S = 0.2


def register(subparsers: Any) -> None:
    """Add `sim-device` to the `ufmd` command line."""
    parser = subparsers.add_parser("sim-device", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    links = parser.add_subparsers(dest="link", required=True)
    serial = links.add_parser("serial", help="a serial DAQ board on a pseudo-terminal")
    serial.add_argument(
        "--link", metavar="PATH", help="also make PATH a symlink to the pty, a stable port for the config"
    )
    serial.set_defaults(handler=_run_serial)
    can = links.add_parser("can", help="a CAN DAQ node on a python-can bus")
    can.add_argument(
        "--interface", default="virtual", help="python-can interface (default: virtual, this process only)"
    )
    can.add_argument("--channel", default="ufm", help="python-can channel (default: ufm)")
    can.add_argument("--node-id", type=_node_id, default=1, help="the node id, 1..127 (default: 1)")
    can.set_defaults(handler=_run_can)
    for link in (serial, can):
        link.add_argument("--config", type=Path, help="TOML file with a [device] table (DeviceConfig)")
        link.add_argument("--lockstep", action="store_true", help="step the rig once per read (virtual-time daemons)")
        link.add_argument("--duration", type=positive_number, metavar="S", help="stop after S seconds (default: at a signal)")
        link.add_argument("--fifo-priority", type=int, default=0, metavar="P",
                          help="run the device's thread under SCHED_FIFO P (as hardware: host load cannot slow it)")


def _node_id(text: str) -> int:
    if not (text.isdigit() and 1 <= int(text) <= 127):
        raise argparse.ArgumentTypeError(f"'{text}': expected a CAN node id 1..127")
    return int(text)


def _device_config(args: argparse.Namespace) -> Any:
    from hal_sim.daq_device import DeviceConfig
    from ufmd.textfile import read_text, toml_tables
    from ufmd.typed import ConfigError, build

    config = DeviceConfig()
    if args.config is not None:
        data = toml_tables(read_text(args.config, ConfigError), str(args.config), ConfigError)
        unknown = sorted(set(data) - {"device"})
        if unknown:
            raise ConfigError(f"{args.config}: unknown section(s) [{'], ['.join(unknown)}]; known: [device]")
        config = build(DeviceConfig, data.get("device", {}), f"{args.config}: [device]")
    return dataclasses.replace(config, clock="lockstep") if args.lockstep else config


def _run_serial(args: argparse.Namespace) -> int:
    from hal_sim.serial_device import SerialDevice

    config = _device_config(args)
    try:
        board = SerialDevice(config, args.link)
    except OSError as exc:
        print(f"ufmd sim-device: error: cannot make the link {args.link}: {exc.strerror}", file=sys.stderr)
        return 2
    with board.start(args.fifo_priority) as device:
        link = f" (link {args.link})" if args.link else ""
        print(f"ufmd sim-device: serial DAQ on {device.port}{link}, clock {device.daq.config.clock}", flush=True)
        return _serve(device, args.duration, args.fifo_priority)


def _run_can(args: argparse.Namespace) -> int:
    from hal_sim.can_device import CanDevice

    config = _device_config(args)
    with CanDevice(config, args.channel, args.node_id, args.interface).start(args.fifo_priority) as device:
        print(
            f"ufmd sim-device: CAN DAQ node {args.node_id} on {args.interface}:{args.channel}, clock {config.clock}",
            flush=True,
        )
        if args.interface == "virtual":
            print(
                "ufmd sim-device: note: python-can's virtual bus reaches this process only; a daemon in "
                "another process needs a real interface (e.g. --interface socketcan --channel vcan0)",
                file=sys.stderr,
                flush=True,
            )
        return _serve(device, args.duration, args.fifo_priority)


def _serve(device: Any, duration_s: float | None, fifo_priority: int) -> int:
    """Run until a signal, the duration, or a failure of the device's thread."""
    if fifo_priority:
        _watch_under_fifo()
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    # What start-up left (numpy, the model, the board's state) is never garbage: frozen, a full
    # collection no longer walks it (22 ms here, and a board answers on time, as hardware has no
    # collector to wait for). After the handlers: a signal meanwhile is a stop like any other.
    gc.collect()
    gc.freeze()
    end_s = math.inf if duration_s is None else time.monotonic() + duration_s
    try:
        while device.running and not stop.wait(min(_CHECK_S, max(0.0, end_s - time.monotonic()))):
            if time.monotonic() >= end_s:
                break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    daq = device.daq
    print(
        f"ufmd sim-device: {daq.reads} reads, {daq.commands} commands, {daq.safes} safe frames, "
        f"{daq.watchdog_trips} watchdog trips, {daq.rejected_frames} rejected frames",
        flush=True,
    )
    if device.error is not None:
        print(f"ufmd sim-device: error: the device failed: {device.error!r}", file=sys.stderr)
        return 1
    return 0


def _watch_under_fifo() -> None:
    """This thread takes the GIL at every check; preempted by a busy neighbour while it holds
    it, it would hold up the device's SCHED_FIFO thread behind it. SCHED_FIFO 1 (below the
    device's thread) keeps normal-priority processes from preempting it."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(1))
    except OSError as exc:
        print(f"ufmd sim-device: note: SCHED_FIFO 1 refused for the watching thread ({exc.strerror})", file=sys.stderr)
