"""`ufmd identify DATA ...`: the order sweep from the command line.

Prints the tables, and with --out writes summary.md/.csv/.json, the best model of each method
(best_<method>.toml) and the PNG figures, all at once at the end (an interrupt leaves the folder
as it was). Exit status 2 for a bad file, column or option, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from ufmd.ident import report
from ufmd.ident.data import DataError, Selection, load, parse_column
from ufmd.ident.estimate import METHODS, EstimationOptions, ParameterBounds
from ufmd.progress import ProgressBar
from ufmd.ident.residuals import CorrelationOptions
from ufmd.ident.sweep import SweepOptions, SweepResult, run_sweep
from ufmd.ident.validation import Split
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
    parser.add_argument("data", type=Path, help="record: .csv (with header), .mat, .npz, or whitespace text")
    parser.add_argument("--ts", type=float, metavar="SECONDS", help="sampling period (default: from the file)")
    parser.add_argument("--input", type=parse_column, metavar="COL", help="input column: name or 0-based position")
    parser.add_argument("--output", type=parse_column, metavar="COL", help="output column: name or 0-based position")
    parser.add_argument("--var", metavar="NAME", help=".mat/.npz: the matrix variable holding the columns")
    parser.add_argument("--time", type=parse_column, metavar="COL", help="time column, for Ts (default: t, t_s, time)")
    parser.add_argument("--orders", type=parse_orders, default=tuple(range(2, 11)), help="e.g. 2-10 or 2,4,6 (default 2-10)")
    parser.add_argument("--methods", type=parse_methods, default=METHODS, help="comma-separated: ls,csa,fpa (default all)")
    parser.add_argument("--nk", type=int, default=1, help="input delay in samples (default 1)")
    parser.add_argument("--split", type=_split, default=Split(), help="validation starts at this sample (400) or fraction (0.4)")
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
    parser.add_argument("--out", type=Path, metavar="DIR", help="write the summaries, best models and figures here")
    parser.add_argument("--no-figures", action="store_true", help="with --out, skip the PNG figures")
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


def _split(text: str) -> Split:
    try:
        return Split.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
        split=args.split,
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
        with staged(args.out) if args.out is not None else contextlib.nullcontext() as folder:
            options = sweep_options(args)
            record = load(args.data, Selection(args.input, args.output, args.var, args.time), args.ts)
            with ProgressBar(enabled=args.progress) as progress:
                result = run_sweep(record, options, progress)
            print(report.terminal_text(result))
            if folder is not None:
                written = report.write(result, folder)
                figures = [] if args.no_figures else _figures(result, folder)
    except (DataError, ValueError) as exc:
        print(f"ufmd: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.out is not None:
        print(f"\nwrote {written.summary_md.name}, {written.summary_csv.name}, {written.summary_json.name}, "
              f"{len(written.models)} model file(s) and {len(figures)} figure(s) to {args.out}")
    return 0


def _figures(result: SweepResult, out: Path) -> list[Path]:
    """matplotlib is imported here, so that a sweep without figures does not pay for it."""
    from ufmd.ident.figures import write_figures

    return write_figures(result, out)
