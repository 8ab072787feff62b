"""`ufmd soak`: hours of the daemon's own composition on the simulated rig under a seeded
scenario, with its invariants checked on every cycle (README, "Soak it")."""

from __future__ import annotations

import argparse
from pathlib import Path

from ufmd.options import endpoint, positive_number

EXIT_OK = 0
EXIT_FAILED = 1

DESCRIPTION = """\
Run the daemon's own loop, supervisor, inbox and telemetry on the simulated rig
under a seeded scenario (gain sets valid and invalid, references, arm, start,
disarm and reset, transient faults), and check on every cycle that the output
is finite, within the DAC range and safe outside RUNNING, that the telemetry has
no gap, that only accepted requests change the state and the gains, and that the
counters never go back. --hours runs in virtual time, as fast as the code goes;
--duration runs in real time with the bus process, a client process setting
gains over Zenoh at 10 Hz, clients that come and go, and a telemetry subscriber.
The report ends with the verdict; the exit status is 1 if the soak failed."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("soak", help="soak the daemon on the simulated rig and check its invariants",
                                   description=DESCRIPTION)
    how_long = parser.add_mutually_exclusive_group(required=True)
    how_long.add_argument("--hours", type=positive_number, metavar="H", help="H hours of virtual time")
    how_long.add_argument("--duration", type=positive_number, metavar="S", help="S seconds of real time")
    parser.add_argument("--seed", type=int, default=0, help="the scenario's seed (default 0)")
    parser.add_argument("--config", type=Path, help="TOML configuration (default: built-in defaults); its backend "
                        "is replaced by the simulated rig, its [[sim.faults]] dropped")
    parser.add_argument("--listen", metavar="ENDPOINT", type=endpoint,
                        help="real time: the daemon's Zenoh endpoint (default: a free loopback TCP port)")
    parser.set_defaults(handler=_cmd_soak)


def _cmd_soak(args: argparse.Namespace) -> int:
    from ufmd import config as config_mod
    from ufmd.config import Config

    config = config_mod.load(args.config) if args.config else Config()
    if args.hours is not None:
        from ufmd.soak.virtual import run_virtual

        report = run_virtual(config, args.seed, args.hours * 3600.0)
    else:
        from ufmd.soak.realtime import run_real_time

        report = run_real_time(config, args.seed, args.duration, args.listen or "")
    print(report.text(), flush=True)
    return EXIT_FAILED if report.failed else EXIT_OK
