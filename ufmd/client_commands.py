"""`ufmd gains`, `ufmd status`, `ufmd cmd` and `ufmd watch`: the operator's side of the bus."""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

from ufmd.bus_config import DEFAULT_ENDPOINT
from ufmd.client import Client, ClientError
from ufmd.messages import COMMANDS, REFERENCE_FIELDS
from ufmd.pid import PidGains
from ufmd.telemetry_schema import FIELDS, Field

EXIT_REJECTED = 1
EXIT_NO_ANSWER = 3


def register(sub: argparse._SubParsersAction) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help=f"the daemon's Zenoh endpoint (default {DEFAULT_ENDPOINT}; repeatable)")
    common.add_argument("--zenoh-config", default="", metavar="FILE", help="a Zenoh JSON5 file (TLS certificates)")
    common.add_argument("--rig", default="rig1", help="the rig id (key prefix ufm/<rig>)")
    common.add_argument("--prefix", default="", help="the key prefix, if not ufm/<rig>")
    common.add_argument("--timeout", type=float, default=3.0, metavar="S", help="how long to wait for an answer")
    common.add_argument("--json", action="store_true", help="print the daemon's answer as JSON")

    gains = sub.add_parser("gains")
    gains_sub = gains.add_subparsers(dest="gains_command", required=True)
    gains_sub.add_parser("get", parents=[common], help="the active gains").set_defaults(handler=_gains_get)
    set_parser = gains_sub.add_parser("set", parents=[common], help="ask the daemon to use new gains")
    set_parser.add_argument("--kp", type=float)
    set_parser.add_argument("--ki", type=float)
    set_parser.add_argument("--kd", type=float)
    set_parser.add_argument("--from", dest="from_file", type=Path, help="a TOML or JSON file with kp, ki, kd")
    set_parser.set_defaults(handler=_gains_set)

    sub.add_parser("status", parents=[common]).set_defaults(handler=_status)

    cmd = sub.add_parser("cmd", parents=[common], description="Commands: " + ", ".join(COMMANDS) + ".")
    cmd.add_argument("name", choices=COMMANDS)
    for name in sorted(REFERENCE_FIELDS):
        cmd.add_argument(f"--{name.replace('_', '-')}", dest=name, type=str if name == "kind" else float,
                         help="for 'reference'")
    cmd.set_defaults(handler=_cmd)

    watch = sub.add_parser("watch", parents=[common])
    watch.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    watch.add_argument("--interval", type=float, default=0.5, metavar="S", help="refresh period")
    watch.set_defaults(handler=_watch)


def _client(args: argparse.Namespace) -> Client:
    return Client(
        connect=tuple(args.connect or (DEFAULT_ENDPOINT,)),
        prefix=args.prefix or f"ufm/{args.rig}",
        zenoh_config=args.zenoh_config,
        timeout_s=args.timeout,
    )


def _answer(args: argparse.Namespace, call) -> tuple[int, dict[str, Any] | None]:
    try:
        with _client(args) as client:
            answer = call(client)
    except ClientError as exc:
        print(f"ufmd: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER, None
    if args.json:
        print(json.dumps(answer, indent=2))
    return (0 if answer.get("ok", True) else EXIT_REJECTED), answer


def _gains_text(gains: dict[str, float]) -> str:
    return f"Kp={gains['kp']:g} Ki={gains['ki']:g} Kd={gains['kd']:g}"


def _gains_get(args: argparse.Namespace) -> int:
    code, answer = _answer(args, lambda c: c.gains())
    if answer and not args.json:
        print(f"{_gains_text(answer['gains'])} (revision {answer['revision']}, since cycle {answer['cycle']})")
    return code


def _gains_from_args(args: argparse.Namespace) -> PidGains:
    values: dict[str, Any] = {}
    if args.from_file:
        text = args.from_file.read_text()
        data = json.loads(text) if text.lstrip().startswith("{") else tomllib.loads(text)
        data = data.get("gains", data)
        values = {k: data[k] for k in ("kp", "ki", "kd") if k in data}
    for key in ("kp", "ki", "kd"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    missing = [k for k in ("kp", "ki", "kd") if k not in values]
    if missing:
        raise ValueError(f"give all three gains: missing {', '.join(missing)}")
    return PidGains(**values)


def _gains_set(args: argparse.Namespace) -> int:
    try:
        gains = _gains_from_args(args)
    except (ValueError, OSError, tomllib.TOMLDecodeError) as exc:
        print(f"ufmd: error: {exc}", file=sys.stderr)
        return 2
    code, answer = _answer(args, lambda c: c.set_gains(gains))
    if answer and not args.json:
        if answer["ok"]:
            print(f"accepted: {_gains_text(answer['gains'])} from cycle {answer['cycle']} (revision {answer['revision']})")
        else:
            print(f"rejected: {answer['reason']}", file=sys.stderr)
    return code


def _status(args: argparse.Namespace) -> int:
    code, answer = _answer(args, lambda c: c.status())
    if answer and not args.json:
        loop = answer["loop"]
        print(f"rig {answer['rig']}: {answer['state']}" + (f" ({answer['fault']})" if answer["fault"] else ""))
        print(f"  gains {_gains_text(answer['gains'])} (revision {answer['gains_revision']}), reference {answer['reference']}")
        print(f"  cycle {answer['cycle']} at {answer['period_s'] * 1e3:g} ms; {loop['overruns']} overruns, "
              f"{loop['missed_periods']} missed; over the last second wake p99 {_us(loop.get('wake_p99_us'))}, "
              f"compute p99 {_us(loop.get('compute_p99_us'))}")
        bus = answer["bus"]
        print(f"  telemetry {bus['telemetry_batches']} batches, {bus['telemetry_lost']} samples lost; "
              f"gains {bus['gains_accepted']} accepted / {bus['gains_rejected']} rejected")
    return code


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f} us"


def _cmd(args: argparse.Namespace) -> int:
    arguments = {k: getattr(args, k) for k in REFERENCE_FIELDS if getattr(args, k) is not None}
    code, answer = _answer(args, lambda c: c.command(args.name, arguments))
    if answer and not args.json:
        text = answer.get("detail") or answer.get("reason", "")
        print(f"{'ok' if answer['ok'] else 'refused'}: {text} (state {answer.get('state', '?')})",
              file=sys.stdout if answer["ok"] else sys.stderr)
    return code


class _WatchState:
    def __init__(self) -> None:
        self.next_seq: int | None = None
        self.samples = 0
        self.lost = 0
        self.batches = 0
        self.last: dict[str, Any] = {}

    def add(self, batch: dict[str, Any]) -> None:
        if self.next_seq is not None and batch["seq"] > self.next_seq:
            self.lost += batch["seq"] - self.next_seq
        self.next_seq = batch["seq"] + batch["n"]
        self.samples += batch["n"]
        self.batches += 1
        self.last = batch


STATE_NAMES = ("IDLE", "ARMED", "RUNNING", "FAULT", "STOPPED")


def _watch(args: argparse.Namespace) -> int:
    try:
        client = _client(args)
    except ClientError as exc:
        print(f"ufmd: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER
    state = _WatchState()
    tty = sys.stdout.isatty()
    started = time.monotonic()
    with client:
        subscriber = client.subscribe_telemetry()
        shown_at, shown_samples = started, 0
        try:
            while args.duration is None or time.monotonic() - started < args.duration:
                sample = subscriber.try_recv()
                if sample is None:
                    time.sleep(0.005)
                else:
                    state.add(client.decode_sample(sample))
                now = time.monotonic()
                if now - shown_at >= args.interval:
                    rate = (state.samples - shown_samples) / (now - shown_at)
                    print(_watch_line(state, rate), end="\r" if tty else "\n", flush=True)
                    shown_at, shown_samples = now, state.samples
        except KeyboardInterrupt:
            pass
    if tty:
        print()
    return 0 if state.samples else EXIT_NO_ANSWER


def _watch_line(state: _WatchState, rate_hz: float) -> str:
    b = state.last
    if not b:
        return "waiting for telemetry..."
    s = STATE_NAMES[b["state"][-1]] if 0 <= b["state"][-1] < len(STATE_NAMES) else str(b["state"][-1])
    values = " ".join(_watch_value(b, f) for f in FIELDS if f.watch)
    return (f"t={b['t'][-1]:9.2f} s {s:<8} {values} | {rate_hz:7.1f} samples/s, {state.samples} received, "
            f"{state.lost} lost | {_gains_text(b['gains'])}")


def _watch_value(batch: dict[str, Any], field: Field) -> str:
    """`key=value unit` for the batch's last sample; "-" where it has none (or the daemon, of an
    older telemetry version, sends no such field)."""
    value = batch.get(field.wire, [None])[-1]
    text = "   -   " if value is None else f"{value:+.4f}" if field.is_float else str(value)
    return f"{field.wire}={text} {field.unit}".rstrip()
