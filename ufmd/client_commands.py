"""`ufmd gains`, `ufmd status`, `ufmd cmd` and `ufmd watch`: the operator's side of the bus."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from ufmd.bus_config import DEFAULT_ENDPOINT
from ufmd.client import AccessDenied, Client, ClientError, TelemetryTally
from ufmd.columns import fit, width_of
from ufmd.messages import COMMANDS, RECORD_ACTIONS, REFERENCE_FIELDS
from ufmd.options import add_experiment_options, endpoint, experiment_fields, positive_number
from ufmd.pid import PidGains
from ufmd.reference import ExperimentConfig, ReferenceConfig
from ufmd.states import STATE_NAMES
from ufmd.telemetry_schema import FIELDS, Field
from ufmd.textfile import read_text, toml_tables
from ufmd.typed import ConfigError

EXIT_REJECTED = 1
EXIT_USAGE = 2
EXIT_NO_ANSWER = 3

COMMANDS_HELP = """\
commands:
  arm        IDLE -> ARMED: the controller reset, the output still safe
  start      ARMED -> RUNNING: the reference starts from its time zero
  disarm     ARMED or RUNNING -> IDLE, the output safe
  stop       the output safe, then the daemon ends (exit 0, or 1 in FAULT)
  reset      FAULT -> IDLE, once the fault's cause is gone
  reference  a new reference (--kind and its parameters), from its time zero
  experiment an identification experiment (--kind and its parameters), from
             now if running, else from the next start; --kind none ends it
  record     start or stop recording a run into the state directory
             (record start [--label TEXT], record stop; ufmd runs lists them)

reference kinds: bang-bang, step (--amplitude-rad, --start-s), square
(--amplitude-rad, --start-s, --period-s, --offset-rad), sine (--amplitude-rad,
--frequency-hz, --offset-rad), hold (--offset-rad).
experiment kinds: prbs (--clock-period-s, --seed, --inverse-repeat-clocks),
steps (--clock-period-s), multisine and chirp (--low-hz, --high-hz); all take
--amplitude-volts, --experiment-duration and --closed-loop. Open loop, the
daemon refuses one whose predicted hub angle leaves the limits."""

#: The unit and the kinds of each reference parameter, for `cmd --help`.
REFERENCE_HELP = {
    "amplitude_rad": "rad", "start_s": "s; step, square", "period_s": "s; square", "frequency_hz": "Hz; sine",
    "offset_rad": "rad; square, sine, hold",
}


def client_options() -> argparse.ArgumentParser:
    """The options that say how to reach the daemon, shared by every client command (parents=)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--connect", action="append", type=endpoint, metavar="ENDPOINT",
                        help=f"the daemon's Zenoh endpoint (default {DEFAULT_ENDPOINT}; repeatable)")
    common.add_argument("--zenoh-config", default="", metavar="FILE", help="a Zenoh JSON5 file (TLS certificates)")
    common.add_argument("--rig", default="rig1", help="the rig id (key prefix ufm/<rig>)")
    common.add_argument("--prefix", default="", help="the key prefix, if not ufm/<rig>")
    common.add_argument("--timeout", type=positive_number, default=3.0, metavar="S",
                        help="how long to wait for an answer")
    return common


def register(sub: argparse._SubParsersAction) -> None:
    common = client_options()
    common.add_argument("--json", action="store_true", help="print the daemon's answer as JSON")

    gains = sub.add_parser("gains", description=(
        "The daemon's active PID gains. Accepted gains apply at once and are kept in the state "
        "directory for the next start; `reset` goes back to the configured ones."))
    gains_sub = gains.add_subparsers(dest="gains_command", required=True, metavar="get|set|reset")
    gains_sub.add_parser("get", parents=[common], help="the active gains and where they came from").set_defaults(
        handler=_gains_get)
    set_parser = gains_sub.add_parser("set", parents=[common], help="ask the daemon to use new gains")
    set_parser.add_argument("--kp", type=float)
    set_parser.add_argument("--ki", type=float)
    set_parser.add_argument("--kd", type=float)
    set_parser.add_argument("--from", dest="from_file", type=Path, metavar="FILE",
                            help="a TOML file with [gains] or kp, ki, kd (gains.toml of ufmd tune), or JSON")
    set_parser.set_defaults(handler=_gains_set)
    gains_sub.add_parser("reset", parents=[common], help="back to the configured gains (validated and audited "
                         "as a set; the next start uses them too)").set_defaults(handler=_gains_reset)

    sub.add_parser("status", parents=[common]).set_defaults(handler=_status)

    cmd = sub.add_parser("cmd", parents=[common], usage="ufmd cmd COMMAND [options]", epilog=COMMANDS_HELP,
                         formatter_class=argparse.RawDescriptionHelpFormatter,
                         description="Send a command to the daemon; it answers with what it did.")
    cmd.add_argument("name", choices=COMMANDS, metavar="COMMAND", help=", ".join(COMMANDS))
    cmd.add_argument("action", nargs="?", choices=RECORD_ACTIONS, metavar="start|stop", help="for record")
    cmd.add_argument("--label", help="for record start: a note kept with the run")
    kinds = tuple(dict.fromkeys(ReferenceConfig.KINDS + ExperimentConfig.KINDS))
    cmd.add_argument("--kind", choices=kinds,
                     help="for reference: the waveform; for experiment: the excitation (see below)")
    for name in sorted(REFERENCE_FIELDS - {"kind"}):
        cmd.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, metavar="X",
                         help=f"for reference ({REFERENCE_HELP[name]})")
    add_experiment_options(cmd)
    cmd.set_defaults(handler=_cmd)

    watch = sub.add_parser("watch", parents=[common])
    watch.add_argument("--duration", type=positive_number, metavar="S", help="stop after S seconds")
    watch.add_argument("--interval", type=positive_number, default=0.5, metavar="S", help="refresh period")
    watch.set_defaults(handler=_watch)


def client_from_args(args: argparse.Namespace) -> Client:
    """A session to the daemon `client_options` named."""
    return Client(
        connect=tuple(args.connect or (DEFAULT_ENDPOINT,)),
        prefix=args.prefix or f"ufm/{args.rig}",
        zenoh_config=args.zenoh_config,
        timeout_s=args.timeout,
    )


def _answer(args: argparse.Namespace, call) -> tuple[int, dict[str, Any] | None]:
    try:
        with client_from_args(args) as client:
            answer = call(client)
    except ClientError as exc:
        print(f"ufmd: {exc}", file=sys.stderr)
        return (EXIT_REJECTED if isinstance(exc, AccessDenied) else EXIT_NO_ANSWER), None
    if args.json:
        print(json.dumps(answer, indent=2))
    return (0 if answer.get("ok", True) else EXIT_REJECTED), answer


def _gains_text(gains: dict[str, float]) -> str:
    return f"Kp={gains['kp']:g} Ki={gains['ki']:g} Kd={gains['kd']:g}"


def _gains_get(args: argparse.Namespace) -> int:
    code, answer = _answer(args, lambda c: c.gains())
    if answer and not args.json:
        print(f"{_gains_text(answer['gains'])} (revision {answer['revision']}, since cycle {answer['cycle']})")
        if "origin" in answer:
            print(f"  {answer['origin']}")
            if answer["configured"] != answer["gains"]:
                print(f"  configured: {_gains_text(answer['configured'])} (ufmd gains reset returns to them)")
    return code


def _gains_from_args(args: argparse.Namespace) -> PidGains:
    values: dict[str, Any] = {}
    if args.from_file:
        values = _gains_in_file(args.from_file)
    for key in ("kp", "ki", "kd"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    missing = [k for k in ("kp", "ki", "kd") if k not in values]
    if missing:
        raise ConfigError(f"give all three gains: missing {', '.join(missing)} (--kp, --ki, --kd, or --from FILE)")
    try:
        return PidGains(**values)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _gains_in_file(path: Path) -> dict[str, Any]:
    """kp, ki and kd of a TOML file (its [gains] table, or at the top) or of a JSON object."""
    text = read_text(path, ConfigError)
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ConfigError(f"{path}: not valid JSON: {exc}") from None
    else:
        try:
            data = toml_tables(text, str(path), ConfigError)
        except ConfigError as exc:
            raise ConfigError(f"{exc} (--from expects TOML with kp, ki, kd, e.g. gains.toml of ufmd tune)") from None
    data = data.get("gains", data) if isinstance(data, dict) else {}
    values = {k: data[k] for k in ("kp", "ki", "kd") if k in data} if isinstance(data, dict) else {}
    if not values:
        raise ConfigError(f"{path}: no kp, ki or kd in it (expected a [gains] table or kp = ... lines)")
    return values


def _gains_set(args: argparse.Namespace) -> int:
    try:
        gains = _gains_from_args(args)
    except ConfigError as exc:
        print(f"ufmd: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return _gains_reply(args, *_answer(args, lambda c: c.set_gains(gains)))


def _gains_reset(args: argparse.Namespace) -> int:
    return _gains_reply(args, *_answer(args, lambda c: c.reset_gains()))


def _gains_reply(args: argparse.Namespace, code: int, answer: dict[str, Any] | None) -> int:
    """What a set or reset did, and what the next start will use."""
    if answer and not args.json:
        if not answer["ok"]:
            print(f"rejected: {answer['reason']}", file=sys.stderr)
            return code
        what = "reset to the configured gains" if answer.get("reset") else "accepted"
        print(f"{what}: {_gains_text(answer['gains'])} from cycle {answer['cycle']} (revision {answer['revision']})")
        saved_to = answer.get("saved_to", "")
        if answer.get("reset"):
            print("  the next start uses the configured gains" + (f" ({saved_to} removed)" if saved_to else ""))
        elif saved_to:
            print(f"  kept in {saved_to} for the next start (ufmd gains reset forgets them)")
        else:
            print("  not kept: the daemon has no state directory; the next start uses the configured gains")
        if answer.get("warning"):
            print(f"  warning: {answer['warning']}", file=sys.stderr)
    return code


def _status(args: argparse.Namespace) -> int:
    code, answer = _answer(args, lambda c: c.status())
    if answer and not args.json:
        loop = answer["loop"]
        bus = answer["bus"]
        print(f"rig {answer['rig']}: {answer['state']}" + (f" ({answer['fault']})" if answer["fault"] else ""))
        print(f"  gains {_gains_text(answer['gains'])} (revision {answer['gains_revision']})")
        if answer.get("gains_origin"):
            print(f"    {answer['gains_origin']}")
        print(f"  reference {answer['reference']}, cycle {answer['cycle']} at {answer['period_s'] * 1e3:g} ms")
        if answer.get("experiment"):
            print(f"  experiment {answer['experiment']}")
        if answer.get("recording"):
            print(f"  recording {answer['recording']} (ufmd cmd record stop ends it)")
        print(f"  {loop['overruns']} overruns, {loop['missed_periods']} missed periods, {loop['misses']} cycles "
              f"without a sample ({loop['late_samples']} answered late)")
        print(f"  last second: wake p99 {_us(loop.get('wake_p99_us'))}, compute p99 {_us(loop.get('compute_p99_us'))}")
        print(f"  telemetry {bus['telemetry_batches']} batches, {bus['telemetry_lost']} samples lost")
        print(f"  requests: gains {bus['gains_accepted']} accepted, {bus['gains_rejected']} rejected; "
              f"commands {bus['commands_accepted']} / {bus['commands_rejected']}")
    return code


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f} us"


def _usage(text: str) -> int:
    print(f"ufmd cmd: error: {text} (see ufmd cmd --help)", file=sys.stderr)
    return EXIT_USAGE


def _cmd(args: argparse.Namespace) -> int:
    given = {k: getattr(args, k) for k in REFERENCE_FIELDS if getattr(args, k) is not None}
    arguments = {**given, **experiment_fields(args)}  # the daemon names any that the command does not take
    if args.name == "record":
        if args.action is None:
            return _usage("record needs start or stop, e.g. ufmd cmd record start")
        arguments = {"action": args.action, **({"label": args.label} if args.label else {})}
    elif args.action is not None or args.label is not None:
        return _usage(f"{args.name}: start, stop and --label are for record only")
    code, answer = _answer(args, lambda c: c.command(args.name, arguments))
    if answer and not args.json:
        text = answer.get("detail") or answer.get("reason", "")
        state = answer.get("state", "?")
        where = "" if state in text else f" (state {state})"
        if args.name == "stop" and answer["ok"]:
            where += "; the daemon ends"
        print(f"{'ok' if answer['ok'] else 'refused'}: {text}{where}", file=sys.stdout if answer["ok"] else sys.stderr)
    return code


#: What a narrow terminal keeps of the watched fields (`fit`'s ranks): r, y and u always, then the
#: loss and rate, the gains, the acceleration; the PID's terms last (the rank of any other field).
WATCH_RANKS = {"r": 0, "y": 0, "u": 0, "accel": 3}


def _watch(args: argparse.Namespace) -> int:
    """Redrawn in place on a terminal (as wide as it is at each redraw), a line each otherwise.
    Ctrl-C ends it as any command (exit 130)."""
    try:
        client = client_from_args(args)
    except ClientError as exc:
        print(f"ufmd: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER
    state = TelemetryTally()
    tty = sys.stdout.isatty()
    started = time.monotonic()
    try:
        with client:
            subscriber = client.subscribe_telemetry()
            shown_at, shown_samples = started, 0
            while args.duration is None or time.monotonic() - started < args.duration:
                sample = subscriber.try_recv()
                if sample is None:
                    time.sleep(0.005)
                else:
                    state.add(client.decode_sample(sample))
                now = time.monotonic()
                if now - shown_at >= args.interval:
                    rate = (state.samples - shown_samples) / (now - shown_at)
                    width = width_of(sys.stdout)
                    line = _watch_line(state, rate, width)
                    print(f"\r{line:<{(width or 1) - 1}}" if tty else line, end="" if tty else "\n", flush=True)
                    shown_at, shown_samples = now, state.samples
    finally:
        if tty:
            print()
    return 0 if state.samples else EXIT_NO_ANSWER


def _watch_line(state: TelemetryTally, rate_hz: float, width: int | None = None) -> str:
    b = state.last
    if not b:
        return "waiting for telemetry..."
    s = STATE_NAMES[b["state"][-1]] if 0 <= b["state"][-1] < len(STATE_NAMES) else str(b["state"][-1])
    values = [(WATCH_RANKS.get(f.wire, 4), _watch_value(b, f)) for f in FIELDS if f.watch]
    return fit([
        (0, f"t={b['t'][-1]:8.2f} s"), (0, f"{s:<7}"), *values, (1, f"| {state.lost} lost, {rate_hz:.0f}/s"),
        (5, f"({state.samples} received)"), (2, f"| {_gains_text(b['gains'])}"),
    ], width)

def _watch_value(batch: dict[str, Any], field: Field) -> str:
    """`key=value unit` for the batch's last sample; "-" where it has none (or the daemon, of an
    older telemetry version, sends no such field)."""
    value = batch.get(field.wire, [None])[-1]
    text = "   -   " if value is None else f"{value:+.4f}" if field.is_float else str(value)
    return f"{field.wire}={text} {field.unit}".rstrip()
