"""`ufmd tune`: tune PID gains on a model and compare them with the heuristic (and the study's)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from ufmd.arx import load_model
from ufmd.pid import HEURISTIC_GAINS, PAPER_FPA_GAINS, GainBounds, PidConfig, PidGains
from ufmd.reference import ReferenceConfig
from ufmd.tune.closed_loop import Rig, Scenario
from ufmd.tune.objective import CRITERIA, Objective
from ufmd.tune.report import compare, markdown_table, write_gains_file, write_summary
from ufmd.tune.tuner import DEFAULT_TUNING_BOUNDS, METHODS, TuneSettings, tune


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
    rig = Rig.like_sim(model)
    scenario = Scenario(ReferenceConfig().build(), args.duration, PidConfig(), args.period)
    settings = _settings(args)
    started = time.perf_counter()
    result = tune(rig, scenario, settings)
    elapsed = time.perf_counter() - started
    baseline = PidGains(*args.baseline) if args.baseline else HEURISTIC_GAINS
    gain_sets = {"heuristic": baseline, "paper FPA": PAPER_FPA_GAINS, f"tuned {args.method.upper()}": result.gains}
    rows, run = compare(rig, scenario, settings.objective, gain_sets)
    args.out.mkdir(parents=True, exist_ok=True)
    header = (
        f"# PID tuning on {model.name or args.model} ({args.method.upper()}, seed {args.seed})\n\n"
        f"{settings.objective.criterion.upper()} over {args.duration:g} s of the bang-bang reference at "
        f"{args.period * 1e3:g} ms; {result.evaluations} evaluations in {elapsed:.2f} s. The first row is the baseline."
    )
    write_gains_file(args.out / "gains.toml", result.gains,
                     f"tuned by ufmd tune --method {args.method} --seed {args.seed} on {model.name or args.model}")
    write_summary(args.out, result, rows, header, settings.objective.criterion)
    from ufmd.tune.figures import write_figures

    write_figures(args.out, run, list(gain_sets), result)
    print(header.replace("# ", "", 1))
    print()
    print(markdown_table(rows, settings.objective.criterion))
    print(f"\ngains: {args.out / 'gains.toml'}")
    if args.push:
        return _push(args, result.gains)
    return 0


def _push(args: argparse.Namespace, gains: PidGains) -> int:
    from ufmd.bus_config import DEFAULT_ENDPOINT
    from ufmd.client import Client, ClientError

    try:
        with Client(connect=tuple(args.connect or (DEFAULT_ENDPOINT,)), prefix=f"ufm/{args.rig}") as client:
            answer = client.set_gains(gains)
    except ClientError as exc:
        print(f"ufmd: push failed: {exc}", file=sys.stderr)
        return 3
    if not answer["ok"]:
        print(f"ufmd: the daemon refused the gains: {answer['reason']}", file=sys.stderr)
        return 1
    print(f"pushed: active from cycle {answer['cycle']} (revision {answer['revision']})")
    return 0
