"""`ufmd demo OUT`: the study in one command, on the simulated rig.

The daemon is started on the simulated rig and driven over Zenoh only, as a lab drives the rig:
an open-loop PRBS excitation run, recorded; identification of that run (LS, CSA and FPA, orders
2-10: the study's Tables 35.1 and 35.2); PID tuning on the identified FPA model, the heuristic
gains against FPA (Table 35.3 on the model); both gain sets pushed over Zenoh in turn, each for a
recorded run of the bang-bang reference (Table 35.3 on the rig). OUT gets summary.md (the three
tables beside the study's and what differs from it), identify/, tune/, report/ (figures) and
rig/ (the daemon's state with the recorded runs and its audit log, and its log). OUT is written
whole at the end: an interrupt or a failure leaves it as it was.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ufmd.demo import steps
from ufmd.demo.rig import DemoError, running_rig
from ufmd.demo.steps import DemoOptions
from ufmd.demo.summary import DemoResult, write
from ufmd.ident import report as ident_report
from ufmd.options import positive_number
from ufmd.output_folder import staged
from ufmd.pid import HEURISTIC_GAINS
from ufmd.progress import ProgressBar
from ufmd.tune.tuner import DEFAULT_TUNING_BOUNDS

FOLDERS = ("identify", "tune", "report", "rig")
STEPS = 6


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path, metavar="OUT", help="the folder to write (replaced if an earlier demo's)")
    defaults = DemoOptions()
    p.add_argument("--seed", type=int, default=defaults.seed, help="of the excitation, the searches and the tuning")
    p.add_argument("--excitation-s", type=positive_number, default=defaults.excitation.duration_s, metavar="S",
                   help=f"length of the excitation run (default {defaults.excitation.duration_s:g})")
    p.add_argument("--tracking-s", type=positive_number, default=defaults.tracking_s, metavar="S",
                   help=f"length of each tracking run (default {defaults.tracking_s:g}, the study's)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars on stderr (default: when it is a terminal)")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    options = DemoOptions.of(args.seed, args.excitation_s, args.tracking_s)
    try:
        with staged(args.out, FOLDERS) as folder:
            result = run_demo(folder, options, args.progress)
            text = write(folder, result)
            name_the_final_folder(folder, Path(os.path.abspath(args.out)))
    except DemoError as exc:
        print(f"ufmd demo: failed: {exc} ({args.out} is as it was)", file=sys.stderr)
        return 1
    print(text, end="")
    print(f"\nufmd demo: {args.out}/summary.md, in {result.total_s:.1f} s", file=sys.stderr)
    return 0


def run_demo(folder: Path, options: DemoOptions, progress_bars: bool | None) -> DemoResult:
    from ufmd.ident.figure_workers import FigureWorkers

    clock = _StepClock()
    with running_rig(folder / "rig") as rig, FigureWorkers() as figure_workers:
        with clock.step("start the daemon on the simulated rig"):
            up = rig.wait_up()
        with clock.step(f"excitation run ({options.excitation.duration_s:g} s, {options.excitation.loop} loop, recorded)"):
            excitation = steps.excitation_run(rig, options)
        with clock.step("identify: LS, CSA, FPA, orders 2-10"), ProgressBar(enabled=progress_bars) as bar:
            sweep = steps.identify(excitation.run, options.seed, bar)
            ident_report.write(sweep, folder / "identify")
            figure_workers.write(sweep, folder / "identify")
        with clock.step("tune: heuristic against FPA on the identified model"), ProgressBar(enabled=progress_bars) as bar:
            tuned_on, row = steps.model_to_tune(sweep)
            (folder / "tune").mkdir()
            tuning = steps.tune(row.estimate.model, f"the identified {tuned_on.upper()} {row.structure.label}",
                                options.seed, folder / "tune", up["period_s"], bar)
        with clock.step(f"two tracking runs ({options.tracking_s:g} s each), gains pushed over Zenoh"):
            heuristic = steps.tracking_run(rig, "heuristic", HEURISTIC_GAINS, options, up["period_s"])
            tuned = steps.tracking_run(rig, "FPA-tuned", tuning.result.gains, options, up["period_s"])
            daemon_exit = rig.stop()
        with clock.step("report: Table 35.3 and figures of the recorded runs"):
            from ufmd.report.analysis import analyse
            from ufmd.report.command import write_report

            analyses = tuple(analyse(r.run, DEFAULT_TUNING_BOUNDS) for r in (heuristic, tuned))
            (folder / "report").mkdir()
            _, recorded_rows = write_report(folder / "report", list(analyses))
    return DemoResult(options, steps.rig_model(excitation.run), excitation, sweep, tuned_on, tuning, (heuristic, tuned),
                      analyses, recorded_rows, daemon_exit, folder, clock.seconds, clock.total_s)


#: The files that name paths: summaries, run metadata, the daemon's log.
TEXT_SUFFIXES = (".md", ".json", ".csv", ".log")


def name_the_final_folder(stage: Path, out: Path) -> None:
    """The files were written in the staging folder and name it (a run's path, the identified
    record's source); once renamed they are in `out`, so they say so."""
    for path in stage.rglob("*"):
        if path.suffix in TEXT_SUFFIXES and path.is_file():
            text = path.read_text(errors="replace")
            if str(stage) in text:
                path.write_text(text.replace(str(stage), str(out)))


class _StepClock:
    """Says each step on stderr as it starts and ends, and keeps its wall time."""

    def __init__(self) -> None:
        self.started = time.perf_counter()
        self.seconds: dict[str, float] = {}

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        number = len(self.seconds) + 1
        print(f"ufmd demo: [{number}/{STEPS}] {name} ...", file=sys.stderr, flush=True)
        began = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - began
        print(f"ufmd demo: [{number}/{STEPS}] done in {self.seconds[name]:.1f} s", file=sys.stderr, flush=True)

    @property
    def total_s(self) -> float:
        return time.perf_counter() - self.started
