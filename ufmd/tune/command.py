"""`ufmd tune`: tune PID gains on a model and compare them with the heuristic (and the study's).

A progress bar on stderr (on a terminal) follows the search; the folder of --out is written all
at once at the end (an interrupt leaves it as it was).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ufmd.arx import load_model
from ufmd.output_folder import staged
from ufmd.pid import HEURISTIC_GAINS, GainBounds, PidGains
from ufmd.progress import ProgressBar
from ufmd.tune.objective import CRITERIA, Objective
from ufmd.tune.report import markdown_table
from ufmd.tune.session import tune_and_write
from ufmd.tune.tuner import DEFAULT_TUNING_BOUNDS, METHODS, TuneSettings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", description=__doc__)
    p.add_argument("--model", default="paper-fpa2", help="a model file or a preset (default paper-fpa2)")
    p.add_argument("--method", choices=METHODS, default="fpa")
    p.add_argument("--out", type=Path, required=True, help="folder for gains.toml, summary.md/.json and figures")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--objective", choices=CRITERIA, default="mse")
    p.add_argument("--overshoot-weight", type=float, default=0.0, help="cost added per %% of overshoot")
    p.add_argument("--saturation-weight", type=float, default=0.0, help="cost added per fraction of time saturated")
    p.add_argument("--population", type=int, help="default 10 (the study's)")
    p.add_argument("--generations", type=int, help="default 150 (the study's)")
    p.add_argument("--baseline", type=float, nargs=3, metavar=("KP", "KI", "KD"),
                   help=f"the heuristic gains to compare with (default {HEURISTIC_GAINS.kp:g} {HEURISTIC_GAINS.ki:g} {HEURISTIC_GAINS.kd:g})")
    for name, (lo, hi) in (("kp", DEFAULT_TUNING_BOUNDS.kp), ("ki", DEFAULT_TUNING_BOUNDS.ki), ("kd", DEFAULT_TUNING_BOUNDS.kd)):
        p.add_argument(f"--{name}-range", type=float, nargs=2, default=(lo, hi), metavar=("MIN", "MAX"))
    p.add_argument("--duration", type=float, default=21.0, help="seconds of the reference simulated")
    p.add_argument("--period", type=float, default=0.01, help="the loop period the gains are for (s)")
    p.add_argument("--push", action="store_true", help="send the tuned gains to a running daemon")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="the daemon's endpoint for --push")
    p.add_argument("--rig", default="rig1", help="the rig id for --push")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: when it is a terminal)")
    p.set_defaults(handler=_run)


def _settings(args: argparse.Namespace) -> TuneSettings:
    base = TuneSettings()
    options = base.fpa if args.method == "fpa" else base.csa
    overrides = {k: v for k, v in (("population", args.population), ("generations", args.generations)) if v is not None}
    options = dataclasses.replace(options, **overrides)
    return TuneSettings(
        method=args.method,
        objective=Objective(args.objective, args.overshoot_weight, args.saturation_weight),
        bounds=GainBounds(tuple(args.kp_range), tuple(args.ki_range), tuple(args.kd_range)),
        fpa=options if args.method == "fpa" else base.fpa,
        csa=options if args.method == "csa" else base.csa,
        seed=args.seed,
    )


def _run(args: argparse.Namespace) -> int:
    model = load_model(args.model)
    try:
        settings = _settings(args)
    except ValueError as exc:  # a budget or a range that cannot be searched
        print(f"ufmd tune: error: {exc}", file=sys.stderr)
        return 2
    baseline = PidGains(*args.baseline) if args.baseline else HEURISTIC_GAINS
    with staged(args.out) as folder, ProgressBar(enabled=args.progress) as progress:
        tuning = tune_and_write(folder, model, model.name or args.model, settings, baseline, args.duration,
                                args.period, progress)
    print(tuning.header.replace("# ", "", 1))
    print()
    print(markdown_table(tuning.rows, tuning.criterion))
    print(f"\ngains: {args.out / 'gains.toml'}")
    if args.push:
        return _push(args, tuning.result.gains)
    return 0


def _push(args: argparse.Namespace, gains: PidGains) -> int:
    from ufmd.bus_config import DEFAULT_ENDPOINT
    from ufmd.client import Client, ClientError

    try:
        with Client(connect=tuple(args.connect or (DEFAULT_ENDPOINT,)), prefix=f"ufm/{args.rig}") as client:
            answer = client.set_gains(gains)
    except ClientError as exc:
        print(f"ufmd: push failed (the gains are in {args.out / 'gains.toml'}): {exc}", file=sys.stderr)
        return 3
    if not answer["ok"]:
        print(f"ufmd: the daemon refused the gains: {answer['reason']}", file=sys.stderr)
        return 1
    print(f"pushed: active from cycle {answer['cycle']} (revision {answer['revision']})")
    return 0
