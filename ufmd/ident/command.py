"""`ufmd identify DATA ...`: the order sweep from the command line.

Prints the tables and the choice of each method's best model with its reason, and with --out
writes summary.md/.csv/.json and the best model of each method (best_<method>.toml), with
--figures the PNG figures too (drawn in worker processes that start while the sweep runs), all
at once at the end (an interrupt leaves the folder as it was). Exit status 2 for a bad file,
column or option, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import Any, Callable

from ufmd.ident import report
from ufmd.ident.data import DETRENDS, DataError, IoRecord, Selection, detrended, load, parse_column
from ufmd.ident.estimate import METHODS, EstimationOptions, ParameterBounds
from ufmd.progress import ProgressBar
from ufmd.ident.residuals import CorrelationOptions
from ufmd.ident.sweep import SweepOptions, run_sweep
from ufmd.ident.validation import NEAR_UNIT_RADIUS, Split
from ufmd.optimize.cuckoo import CuckooOptions
from ufmd.optimize.flower import FlowerOptions
from ufmd.output_folder import staged

EXIT_USAGE = 2


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "identify",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("data", type=Path, help="record: .csv, .mat (v4-v7.3), .npz, whitespace text (.dat), or a run folder (ufmd runs)")
    parser.add_argument("--ts", type=float, metavar="SECONDS", help="sampling period (default: from the file)")
    parser.add_argument("--input", type=parse_column, metavar="COL", help="input column: name or 0-based position")
    parser.add_argument("--output", type=parse_column, metavar="COL", help="output column: name or 0-based position")
    parser.add_argument("--var", metavar="NAME", help=".mat/.npz: the matrix variable holding the columns")
    parser.add_argument("--time", type=parse_column, metavar="COL", help="time column, for Ts (default: t, t_s, time)")
    parser.add_argument("--units", type=_units, metavar="IN,OUT", help="units of input and output, for the figures (default: from the file)")
    parser.add_argument("--validate", type=Path, metavar="FILE", help="a separate validation record (the data is then all estimation)")
    parser.add_argument("--validate-input", type=parse_column, metavar="COL", help="its input column (default: as --input)")
    parser.add_argument("--validate-output", type=parse_column, metavar="COL", help="its output column (default: as --output)")
    split = parser.add_mutually_exclusive_group()
    split.add_argument("--split", type=_split_fraction, dest="split", metavar="FRACTION", help="validation starts at this fraction of the record, in (0, 1): 0.7")
    split.add_argument("--split-at", type=_split_sample, dest="split", metavar="SAMPLE", help="validation starts at this sample (0-based; default 400, the study's)")
    parser.add_argument("--detrend", choices=DETRENDS, default="none", help="remove the mean or the linear trend of u and y, of each record (default none)")
    parser.add_argument("--orders", type=parse_orders, default=tuple(range(2, 11)), help="e.g. 2-10 or 2,4,6 (default 2-10)")
    parser.add_argument("--methods", type=parse_methods, default=METHODS, help="comma-separated: ls,csa,fpa (default all)")
    parser.add_argument("--nk", type=int, default=1, help="input delay in samples (default 1)")
    parser.add_argument("--allow-unstable", action="store_true", help="let unstable models be chosen (for an unstable plant): judged on their one-step fit")
    parser.add_argument("--near-unit", type=float, default=NEAR_UNIT_RADIUS, metavar="R", help=f"flag stable poles with |p| > R (default {NEAR_UNIT_RADIUS:g})")
    parser.add_argument("--a-bound", type=_a_bound, default=3.0, metavar="X|stable", help="search box for a_i: |a_i| <= X, or 'stable' for |a_i| <= C(na, i) (default 3)")
    parser.add_argument("--b-bound", type=float, default=2.0, metavar="X", help="search box for b_j: |b_j| <= X (default 2)")
    parser.add_argument("--generations", type=int, metavar="G", help="generations of both searches (default 600)")
    parser.add_argument("--population", type=int, metavar="N", help="population of both searches (default 20)")
    parser.add_argument("--csa-abandon", choices=("components", "worst"), default="components", help="CSA's abandonment: reference code (components) or the 2009 paper (worst)")
    parser.add_argument("--fpa-p-is", choices=("local", "global"), default="local", help="FPA's p: probability of the local move (reference code) or the global one (paper)")
    parser.add_argument("--fpa-local-from", choices=("flower", "last-candidate"), default="flower", help="FPA's local move starts from the flower (paper) or its last candidate (reference code)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the searches (default 0)")
    parser.add_argument("--lags", type=int, default=20, help="lags of the residual correlation tests (default 20)")
    parser.add_argument("--level", type=float, default=0.95, help="confidence level of the tests and bands (default 0.95)")
    parser.add_argument("--out", type=Path, metavar="DIR", help="write the summaries and best models here")
    parser.add_argument("--figures", action="store_true", help="with --out, the PNG figures too")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bar on stderr (default: when it is a terminal)")
    parser.set_defaults(handler=run)


def parse_orders(text: str) -> tuple[int, ...]:
    orders: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        try:
            first, last = int(low), int(high) if high else int(low)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}': expected orders as 2-10 or 2,4,6") from None
        if first > last:
            raise argparse.ArgumentTypeError(f"'{part}': the range runs downwards; write {last}-{first}")
        if first < 1:
            raise argparse.ArgumentTypeError(f"'{part}': an order is 1 or more")
        orders += range(first, last + 1)
    return tuple(sorted(set(orders)))


def parse_methods(text: str) -> tuple[str, ...]:
    methods = tuple(m.strip().lower() for m in text.split(",") if m.strip())
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise argparse.ArgumentTypeError(f"methods '{text}': expected some of {','.join(METHODS)}")
    return methods


def _split_fraction(text: str) -> Split:
    return _parsed(Split.at_fraction, text)


def _split_sample(text: str) -> Split:
    return _parsed(Split.at_sample, text)


def _parsed(parse: Callable[[str], Split], text: str) -> Split:
    try:
        return parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _units(text: str) -> tuple[str, str]:
    units = tuple(part.strip() for part in text.split(","))
    if len(units) != 2 or not all(units):
        raise argparse.ArgumentTypeError(f"units '{text}': expected the input's and the output's, as V,rad")
    return units[0], units[1]


def _a_bound(text: str) -> float | None:
    if text.strip().lower() == "stable":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a-bound '{text}': expected a number or 'stable'") from None


def sweep_options(args: argparse.Namespace) -> SweepOptions:
    budget = {k: v for k, v in (("generations", args.generations), ("population", args.population)) if v is not None}
    return SweepOptions(
        orders=args.orders,
        methods=args.methods,
        nk=args.nk,
        split=args.split or Split(),
        allow_unstable=args.allow_unstable,
        near_unit_radius=args.near_unit,
        estimation=EstimationOptions(
            bounds=ParameterBounds(args.a_bound, args.b_bound),
            cuckoo=CuckooOptions(abandon=args.csa_abandon, **budget),
            flower=FlowerOptions(p_is=args.fpa_p_is, local_from=args.fpa_local_from, **budget),
        ),
        correlation=CorrelationOptions(args.lags, args.level),
        seed=args.seed,
    )


def run(args: argparse.Namespace) -> int:
    try:
        _check_combination(args)
        with staged(args.out) if args.out is not None else contextlib.nullcontext() as folder:
            options = sweep_options(args)
            record, validation = _records(args)
            with _figure_workers(args.figures) as workers:
                with ProgressBar(enabled=args.progress) as progress:
                    result = run_sweep(record, options, progress, validation)
                print(report.terminal_text(result))
                if folder is not None:
                    written = report.write(result, folder)
                    figures = workers.write(result, folder) if args.figures else []
    except (DataError, ValueError) as exc:
        print(f"ufmd: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.out is not None:
        print(f"\nwrote {written.summary_md.name}, {written.summary_csv.name}, {written.summary_json.name}, "
              f"{len(written.models)} model file(s) and {len(figures)} figure(s) to {args.out}")
    return 0


def _check_combination(args: argparse.Namespace) -> None:
    if args.figures and args.out is None:
        raise ValueError("--figures needs --out DIR: the folder to write them to")
    if args.validate is not None and args.split is not None:
        raise ValueError("--validate gives the validation record: --split/--split-at would split the data as well")
    if args.validate is None and (args.validate_input is not None or args.validate_output is not None):
        raise ValueError("--validate-input/--validate-output choose the columns of --validate FILE: give it")


def _records(args: argparse.Namespace) -> tuple[IoRecord, IoRecord | None]:
    input_unit, output_unit = args.units if args.units else (None, None)
    selection = Selection(args.input, args.output, args.var, args.time, input_unit, output_unit)
    record = detrended(load(args.data, selection, args.ts), args.detrend)
    if args.validate is None:
        return record, None
    chosen = Selection(
        args.validate_input if args.validate_input is not None else args.input,
        args.validate_output if args.validate_output is not None else args.output,
        args.var, args.time, input_unit, output_unit,
    )
    return record, detrended(load(args.validate, chosen, args.ts), args.detrend)


def _figure_workers(wanted: bool) -> contextlib.AbstractContextManager[Any]:
    """The processes that draw the figures, started before the sweep (ufmd.ident.figure_workers)."""
    if not wanted:
        return contextlib.nullcontext()
    from ufmd.ident.figure_workers import FigureWorkers

    return FigureWorkers()
