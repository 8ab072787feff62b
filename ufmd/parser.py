"""The `ufmd` command's parser, and the sub-commands that live here: `run`, `check-config`,
`model` and `completion`.

Every other sub-command lives in a module of its own that is imported only when that
sub-command is chosen (as git dispatches to its commands), so that the daemon and the client
commands never load the offline tools (numba, matplotlib, scipy.signal and scipy.stats) nor each
other's machinery. ufmd.cli, which calls this module, turns every ending into one line.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import logging
import os
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ufmd import __version__
from ufmd.options import add_experiment_options, endpoint, experiment_fields, positive_number

if TYPE_CHECKING:
    from ufmd.config import Config

EXIT_OK = 0
EXIT_USAGE = 2  # a bad option, file or value

DESCRIPTION = """\
ufmd runs the PID control loop of the underwater flexible manipulator rig, or of
its simulated twin, and talks to it from other terminals: its status, its gains,
arm, start and stop. It also identifies ARX models from recorded runs and tunes
PID gains on them."""

EPILOG = """\
first steps (from the repository, with the simulated rig):
  ufmd run --sim --state-dir .ufmd/state   start the daemon (state kept there)
  ufmd status                              in another terminal: what it does
  ufmd cmd arm; ufmd cmd start             move the simulated arm
  ufmd gains reset                         back to the configured gains
  ufmd cmd stop                            output safe, then the daemon ends

exit status: 0 done, 1 refused or faulted, 2 bad option or input, 3 no answer
from the daemon, 130 interrupted (Ctrl-C), 143 terminated (SIGTERM).
shell completion: eval "$(ufmd completion bash)" (or zsh) in your shell's rc.
--debug shows the traceback of an unexpected error."""


@dataclass(frozen=True)
class Subcommand:
    module: str  # its `register(subparsers)` adds the parsers of every sub-command it serves
    help: str


#: The sub-commands of other modules: the one line `ufmd --help` shows for each, and where it lives.
SUBCOMMANDS: dict[str, Subcommand] = {
    "gains": Subcommand("ufmd.client_commands", "get, set or reset the active PID gains"),
    "status": Subcommand("ufmd.client_commands", "the daemon's state and statistics"),
    "cmd": Subcommand("ufmd.client_commands", "send a command to the daemon (arm, start, stop, ...)"),
    "watch": Subcommand("ufmd.client_commands", "a live view of the telemetry"),
    "dashboard": Subcommand("ufmd.dashboard.command", "a live operator page in the browser: plots, state, gains, commands"),
    "identify": Subcommand("ufmd.ident.command", "identify ARX models of a recorded run (LS, CSA, FPA)"),
    "tune": Subcommand("ufmd.tune.command", "tune PID gains on an ARX model (FPA or CSA)"),
    "runs": Subcommand("ufmd.runs_command", "the recorded runs: list, show, export as CSV or MATLAB .mat"),
    "report": Subcommand("ufmd.report.command", "the study's Table 35.3 and figures from recorded runs"),
    "demo": Subcommand("ufmd.demo.command", "the study end to end on the simulated rig, into one folder"),
    "sim-device": Subcommand("hal_sim.device_command", "run an emulated DAQ board (serial pty or CAN)"),
    "soak": Subcommand("ufmd.soak.command", "soak the daemon on the simulated rig and check its invariants"),
}


class Parser(argparse.ArgumentParser):
    """Every parser of the tree: `--version` and `--debug` everywhere, errors in one line."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.add_help:  # a parser that only lends options (parents=) has no help of its own
            self.add_argument("--version", action="version", version=f"ufmd {__version__}")
            self.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {_with_suggestion(message)} (see {self.prog} --help)\n")


def _with_suggestion(message: str) -> str:
    """argparse's "invalid choice: 'x' (choose from ...)" with the closest choice named."""
    match = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if not match:
        return message
    choices = re.findall(r"'([^']*)'", match.group(2))
    close = difflib.get_close_matches(match.group(1), choices, n=1)
    hint = f"did you mean '{close[0]}'?" if close else f"expected one of {', '.join(choices)}"
    return f"{message[:match.start()]}unknown '{match.group(1)}'; {hint}"


def parse(argv: list[str]) -> argparse.Namespace:
    """The options of `argv`; with the shell asking for completions, answer it and exit."""
    if "_ARGCOMPLETE" in os.environ:
        _complete()
    return _parser(_chosen(argv)).parse_args(argv)


def set_up_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    warnings.simplefilter("default")
    warnings.showwarning = _log_warning


def _log_warning(message: Warning | str, category: type[Warning], *_: object, **__: object) -> None:
    logging.getLogger("ufmd").warning("%s", message)


def _chosen(argv: list[str]) -> str | None:
    """The sub-command named on the command line (its first word that is not an option)."""
    return next((word for word in argv if not word.startswith("-")), None)


def _complete() -> None:
    """Answer the shell's completion request (argcomplete reads COMP_LINE and exits), with the
    full parser of the sub-command being typed."""
    import argcomplete

    line = os.environ.get("COMP_LINE", "")
    words = line[:int(os.environ.get("COMP_POINT", len(line)))].split()[1:]
    argcomplete.autocomplete(_parser(_chosen(words[:-1] if words and not line.endswith(" ") else words)))


def _parser(chosen: str | None = None) -> argparse.ArgumentParser:
    """The parser, with the full parsers of `chosen`'s module and one-line entries for the rest."""
    parser = Parser(prog="ufmd", description=DESCRIPTION, epilog=EPILOG,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run the control daemon", description=(
        "Run the control daemon: the loop, its safety supervisor and its Zenoh interface. It comes "
        "up IDLE: `ufmd cmd arm` and `ufmd cmd start` move the arm. Ctrl-C, SIGTERM or `ufmd cmd "
        "stop` end it with the output safe. Real-time runs keep their gains, audit log and run "
        "record in the state directory ([daemon] state_dir, /var/lib/ufmd by default)."))
    run.add_argument("--config", type=Path, help="TOML configuration file (default: built-in defaults)")
    run.add_argument("--sim", action="store_true", help="use the simulated rig whatever the configuration says")
    run.add_argument("--duration", type=positive_number, metavar="S", help="stop after S seconds (of loop time)")
    run.add_argument("--virtual-time", action="store_true", help="run as fast as possible in simulated time")
    run.add_argument("--listen", action="append", type=endpoint, metavar="ENDPOINT",
                     help="Zenoh endpoint to listen on (repeatable)")
    run.add_argument("--no-bus", action="store_true", help="run without the Zenoh interface")
    run.add_argument("--state-dir", metavar="DIR", help="where the gains, the audit log and the run record are kept")
    run.add_argument("--autostart", action="store_true",
                     help="arm and start once up, as [daemon] autostart (only after a clean end of the last run)")
    run.add_argument("--record", type=Path, metavar="FILE", help="record every cycle to FILE (CSV, written at the end)")
    run.add_argument("--gains", type=Path, metavar="FILE", help="start with the [gains] of FILE (e.g. from ufmd tune)")
    run.add_argument("--kp", type=float, help="override the configured proportional gain")
    run.add_argument("--ki", type=float, help="override the configured integral gain")
    run.add_argument("--kd", type=float, help="override the configured derivative gain")
    if chosen == "run":  # the experiment's options need numpy: only for the command that has them
        from ufmd.reference import ExperimentConfig

        run.add_argument("--experiment", choices=ExperimentConfig.KINDS, metavar="KIND",
                         help=f"play an identification experiment from the start ({', '.join(ExperimentConfig.KINDS)}; "
                              "as [experiment] kind), for --duration unless --experiment-duration")
        add_experiment_options(run)
    run.set_defaults(handler=_cmd_run, experiment=None)

    check = sub.add_parser("check-config", help="validate a configuration file")
    check.add_argument("file", type=Path)
    check.set_defaults(handler=_cmd_check_config)

    model = sub.add_parser("model", help="show an ARX model: a preset name or a model file")
    model.add_argument("model", help="preset (paper-fpa2, or paper-csa3: the study's CSA ARX(3) as printed, unstable) or path to a model TOML file")
    model.set_defaults(handler=_cmd_model)

    completion = sub.add_parser("completion", help="print the shell code of tab completion",
                                description='Tab completion of ufmd\'s commands and options: add '
                                '`eval "$(ufmd completion bash)"` to ~/.bashrc (or zsh, ~/.zshrc).')
    completion.add_argument("shell", choices=("bash", "zsh"))
    completion.set_defaults(handler=_cmd_completion)

    if chosen in SUBCOMMANDS:
        importlib.import_module(SUBCOMMANDS[chosen].module).register(sub)
    for name, entry in SUBCOMMANDS.items():
        if name not in sub.choices:
            sub.add_parser(name, help=entry.help)  # replaced by the real parser when chosen
    return parser


def _cmd_run(args: argparse.Namespace) -> int:
    import dataclasses

    from ufmd import config as config_mod
    from ufmd.config import Config, ConfigError
    from ufmd.daemon import RunOptions, run
    from ufmd.pid import PidGains

    if args.virtual_time and args.duration is None:
        raise ConfigError("--virtual-time needs --duration S, how long to simulate (e.g. --duration 21)")
    config = config_mod.load(args.config) if args.config else Config()
    if args.sim:
        config = dataclasses.replace(config, hal=dataclasses.replace(config.hal, backend="sim"))
    if args.listen or args.no_bus:
        bus = dataclasses.replace(config.bus, enabled=not args.no_bus, listen=tuple(args.listen or config.bus.listen))
        config = dataclasses.replace(config, bus=bus)
    if args.state_dir is not None:
        config = dataclasses.replace(config, daemon=dataclasses.replace(config.daemon, state_dir=args.state_dir))
    config = _with_experiment(config, args)
    overrides = dataclasses.asdict(config_mod.load_gains_file(args.gains)) if args.gains else {}
    given = [f"--{k}" for k in ("kp", "ki", "kd") if getattr(args, k) is not None]
    overrides.update({k[2:]: getattr(args, k[2:]) for k in given})
    gains_from = ", ".join(([f"--gains {args.gains}"] if args.gains else []) + given)
    if overrides:
        try:
            gains = PidGains(**{**dataclasses.asdict(config.gains), **overrides})
        except ValueError as exc:
            raise ConfigError(f"{gains_from}: {exc}") from None
        problem = config.gain_bounds.violation(gains)
        if problem:
            where = "" if config.source == "<defaults>" else f" in {config.source}"
            raise ConfigError(f"{gains_from}: {problem} of [gain_bounds]{where}")
        config = dataclasses.replace(config, gains=gains)
    options = RunOptions(duration_s=args.duration, virtual_time=args.virtual_time, gains_from=gains_from,
                         record_path=args.record, autostart=args.autostart)
    return run(config, options)


def _with_experiment(config: Config, args: argparse.Namespace) -> Config:
    """[experiment] with what the command line changes: --experiment KIND and its parameters,
    lasting --duration unless --experiment-duration says otherwise."""
    import dataclasses

    from ufmd.config import ConfigError, experiment_violation
    from ufmd.reference import ExperimentConfig
    from ufmd.typed import build

    fields = experiment_fields(args)
    if args.experiment is not None:
        fields["kind"] = args.experiment
        if "duration_s" not in fields and args.duration is not None:
            fields["duration_s"] = args.duration
    if not fields:
        return config
    table = {**dataclasses.asdict(config.experiment), **fields}
    if table["kind"] == "none" and set(fields) - {"kind"}:
        raise ConfigError("experiment options without an experiment: choose one with --experiment KIND "
                          f"({', '.join(ExperimentConfig.KINDS[1:])})")
    config = dataclasses.replace(config, experiment=build(ExperimentConfig, table, "--experiment"))
    refused = experiment_violation(config)
    if refused:
        raise ConfigError(f"--experiment: {refused}")
    return config


def _cmd_check_config(args: argparse.Namespace) -> int:
    from ufmd import config as config_mod

    config = config_mod.load(args.file)
    config_mod.check_on_this_machine(config)
    print(f"{args.file}: ok (backend {config.hal.backend}, period {config.loop.period_s:g} s)")
    return EXIT_OK


def _cmd_model(args: argparse.Namespace) -> int:
    from ufmd.arx import load_model

    model = load_model(args.model)
    print(model.to_toml(), end="")
    print(f"# poles: {', '.join(f'{p:.6g}' for p in model.poles())}")
    print(f"# {model.stability_text()}")
    return EXIT_OK


def _cmd_completion(args: argparse.Namespace) -> int:
    import argcomplete

    print(argcomplete.shellcode(["ufmd"], shell=args.shell), end="")
    return EXIT_OK
