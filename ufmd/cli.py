"""`ufmd ...`: the command line. Each sub-command parses its options and hands over.

`run`, `check-config` and `model` live here; every other sub-command lives in a module of its
own that is imported only when that sub-command is chosen (as git dispatches to its commands),
so that the daemon and the client commands never load the offline tools (numba, matplotlib,
scipy.signal and scipy.stats) nor each other's machinery.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import warnings
from pathlib import Path

import importlib
from dataclasses import dataclass

from ufmd import config as config_mod
from ufmd.arx import ModelError, load_model
from ufmd.config import Config, ConfigError
from ufmd.hal import HalError
from ufmd.pid import PidGains

EXIT_USAGE = 2


@dataclass(frozen=True)
class Subcommand:
    module: str  # its `register(subparsers)` adds the parsers of every sub-command it serves
    help: str


#: The sub-commands of other modules: the one line `ufmd --help` shows for each, and where it lives.
SUBCOMMANDS: dict[str, Subcommand] = {
    "gains": Subcommand("ufmd.client_commands", "get or set the active PID gains"),
    "status": Subcommand("ufmd.client_commands", "the daemon's state and statistics"),
    "cmd": Subcommand("ufmd.client_commands", "send a command to the daemon (arm, start, reset, ...)"),
    "watch": Subcommand("ufmd.client_commands", "a live view of the telemetry"),
    "identify": Subcommand(
        "ufmd.ident.command", "identify ARX models (orders 2-10) by least squares, Cuckoo Search and Flower Pollination"
    ),
    "tune": Subcommand("ufmd.tune.command", "tune PID gains on an ARX model (FPA or CSA) against heuristic gains"),
    "sim-device": Subcommand("hal_sim.device_command", "run an emulated DAQ board standalone (serial pty or CAN node)"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = _parser(_chosen(argv))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    warnings.simplefilter("default")
    warnings.showwarning = _log_warning
    try:
        return args.handler(args)
    except (ConfigError, ModelError) as exc:
        print(f"ufmd: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except HalError as exc:
        print(f"ufmd: hardware error: {exc}", file=sys.stderr)
        return 1


def _log_warning(message: Warning | str, category: type[Warning], *_: object, **__: object) -> None:
    logging.getLogger("ufmd").warning("%s", message)


def _chosen(argv: list[str]) -> str | None:
    """The sub-command named on the command line (its first word that is not an option)."""
    return next((word for word in argv if not word.startswith("-")), None)


def _parser(chosen: str | None = None) -> argparse.ArgumentParser:
    """The parser, with the full parsers of `chosen`'s module and one-line entries for the rest."""
    parser = argparse.ArgumentParser(
        prog="ufmd", description="ufmd: the control daemon of the underwater flexible manipulator rig, "
        "its clients, and the identification and tuning tools."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run the control daemon")
    run.add_argument("--config", type=Path, help="TOML configuration file (default: built-in defaults)")
    run.add_argument("--sim", action="store_true", help="use the simulated rig whatever the configuration says")
    run.add_argument("--duration", type=_positive_float, metavar="S", help="stop after S seconds (of loop time)")
    run.add_argument("--virtual-time", action="store_true", help="run as fast as possible in simulated time")
    run.add_argument("--listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on (repeatable)")
    run.add_argument("--no-bus", action="store_true", help="run without the Zenoh interface")
    run.add_argument("--state-dir", help="where the active gains and the audit log are kept")
    run.add_argument("--autostart", action="store_true",
                     help="arm and start the reference once up, as [daemon] autostart (only after a clean end of the last run)")
    run.add_argument("--record", type=Path, metavar="FILE", help="record every cycle of the run to FILE (CSV, written at the end)")
    run.add_argument("--gains", type=Path, metavar="FILE", help="start with the [gains] of FILE (e.g. from ufmd tune)")
    run.add_argument("--kp", type=float, help="override the configured proportional gain")
    run.add_argument("--ki", type=float, help="override the configured integral gain")
    run.add_argument("--kd", type=float, help="override the configured derivative gain")
    run.set_defaults(handler=_cmd_run)

    check = sub.add_parser("check-config", help="validate a configuration file")
    check.add_argument("file", type=Path)
    check.set_defaults(handler=_cmd_check_config)

    model = sub.add_parser("model", help="show an ARX model: a preset name or a model file")
    model.add_argument("model", help="preset (paper-fpa2) or path to a model TOML file")
    model.set_defaults(handler=_cmd_model)

    if chosen in SUBCOMMANDS:
        importlib.import_module(SUBCOMMANDS[chosen].module).register(sub)
    for name, entry in SUBCOMMANDS.items():
        if name not in sub.choices:
            sub.add_parser(name, help=entry.help)  # replaced by the real parser when chosen
    return parser


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text}: expected a number > 0")
    return value


def _load_config(path: Path | None) -> Config:
    return config_mod.load(path) if path else Config()


def _cmd_run(args: argparse.Namespace) -> int:
    from ufmd.daemon import RunOptions, run

    if args.virtual_time and args.duration is None:
        print("ufmd: error: --virtual-time needs --duration", file=sys.stderr)
        return EXIT_USAGE
    config = _load_config(args.config)
    if args.sim:
        config = dataclasses.replace(config, hal=dataclasses.replace(config.hal, backend="sim"))
    if args.listen or args.no_bus:
        bus = dataclasses.replace(config.bus, enabled=not args.no_bus, listen=tuple(args.listen or config.bus.listen))
        config = dataclasses.replace(config, bus=bus)
    if args.state_dir is not None:
        config = dataclasses.replace(config, daemon=dataclasses.replace(config.daemon, state_dir=args.state_dir))
    overrides = dataclasses.asdict(config_mod.load_gains_file(args.gains)) if args.gains else {}
    overrides.update({k: getattr(args, k) for k in ("kp", "ki", "kd") if getattr(args, k) is not None})
    if overrides:
        try:
            gains = PidGains(**{**dataclasses.asdict(config.gains), **overrides})
        except ValueError as exc:
            print(f"ufmd: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        problem = config.gain_bounds.violation(gains)
        if problem:
            print(f"ufmd: error: {problem} of [gain_bounds]", file=sys.stderr)
            return EXIT_USAGE
        config = dataclasses.replace(config, gains=gains)
    options = RunOptions(duration_s=args.duration, virtual_time=args.virtual_time, persisted_gains=not overrides,
                         record_path=args.record, autostart=args.autostart)
    return run(config, options)


def _cmd_check_config(args: argparse.Namespace) -> int:
    config = config_mod.load(args.file)
    print(f"{args.file}: ok (backend {config.hal.backend}, period {config.loop.period_s:g} s)")
    return 0


def _cmd_model(args: argparse.Namespace) -> int:
    model = load_model(args.model)
    print(model.to_toml(), end="")
    print(f"# poles: {', '.join(f'{p:.6g}' for p in model.poles())}")
    print(f"# {model.stability_text()}")
    return 0
