"""Option types the sub-commands share: argparse calls them on the text given and prints the
reason they raise, so each says what is expected."""

from __future__ import annotations

import argparse

from ufmd.bus_config import endpoint as endpoint_form


def positive_number(text: str) -> float:
    """An option's value that must be a finite number > 0 (seconds, mostly)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"'{text}': expected a number > 0")
    return value


def endpoint(text: str) -> str:
    """An option's Zenoh endpoint, checked for its form before Zenoh sees it."""
    try:
        return endpoint_form(text)
    except ValueError as exc:  # argparse would print "invalid endpoint value" without the reason
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_experiment_options(parser: argparse.ArgumentParser) -> None:
    """The parameters of an identification experiment (`ufmd run --experiment`, `ufmd cmd
    experiment`), each stored under its ExperimentConfig field; the kind is the caller's option."""
    from ufmd.reference import ExperimentConfig  # here: numpy, for the commands that have experiments only

    defaults = ExperimentConfig()
    group = parser.add_argument_group("identification experiment (ufmd.reference.ExperimentConfig)")
    group.add_argument("--closed-loop", dest="loop", action="store_const", const="closed", default=None,
                       help="add the excitation to the PID's output (default: open loop, the output is the excitation)")
    group.add_argument("--amplitude-volts", dest="amplitude_volts", type=positive_number, metavar="V",
                       help=f"its amplitude, within the output limits (default {defaults.amplitude_volts:g})")
    group.add_argument("--experiment-duration", dest="duration_s", type=positive_number, metavar="S",
                       help=f"how long it plays (default {defaults.duration_s:g}; ufmd run: its --duration if given)")
    group.add_argument("--clock-period-s", dest="clock_period_s", type=positive_number, metavar="S",
                       help=f"prbs: its clock; steps: each level's length; whole loop periods "
                            f"(default {defaults.clock_period_s:g})")
    group.add_argument("--low-hz", dest="low_hz", type=positive_number, metavar="HZ",
                       help=f"multisine: its lowest harmonic; chirp: its start (default {defaults.low_hz:g})")
    group.add_argument("--high-hz", dest="high_hz", type=positive_number, metavar="HZ",
                       help=f"multisine: its highest harmonic; chirp: its end (default {defaults.high_hz:g})")
    group.add_argument("--seed", dest="seed", type=int, metavar="N", help=f"prbs: the seed of its levels "
                       f"(default {defaults.seed})")
    group.add_argument("--inverse-repeat-clocks", dest="inverse_repeat_clocks", type=int, metavar="N",
                       help="prbs: repeat its levels with the sign reversed after N clocks, so that an open-loop "
                            "near-integrator comes back (default 0: never)")


#: The ExperimentConfig fields `add_experiment_options` sets.
EXPERIMENT_OPTIONS = ("loop", "amplitude_volts", "duration_s", "clock_period_s", "low_hz", "high_hz", "seed",
                      "inverse_repeat_clocks")


def experiment_fields(args: argparse.Namespace) -> dict[str, object]:
    """The experiment's fields the command line gave."""
    return {name: getattr(args, name) for name in EXPERIMENT_OPTIONS if getattr(args, name, None) is not None}
