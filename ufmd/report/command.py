"""`ufmd report RUN [RUN ...]`: the study's Table 35.3 from recorded runs (overshoot and
steady-state error of the positive and the negative pulse, MSE, and each run's improvement over
the first), each run's segments, the figures, and the warnings. The folder of `--out` is
written all at once at the end (an interrupt leaves it as it was)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from ufmd import metrics
from ufmd.output_folder import staged
from ufmd.run_files import find_run
from ufmd.report.analysis import RunAnalysis, analyse
from ufmd.runs_command import state_dir_option
from ufmd.tune.report import GainSetRow, gain_set_rows, markdown_table
from ufmd.tune.tuner import DEFAULT_TUNING_BOUNDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", description=__doc__)
    p.add_argument("runs", nargs="+", metavar="RUN", help="recorded runs (id, start of an id, or folder); the "
                   "first is the baseline the others' improvement is measured against")
    p.add_argument("--out", type=Path, default=Path("report"), help="folder for summary.md/.json and the figures "
                   "(default report/)")
    state_dir_option(p)
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    analyses = [analyse(find_run(args.state_dir, name), DEFAULT_TUNING_BOUNDS) for name in args.runs]
    with staged(args.out) as folder:
        text, _ = write_report(folder, analyses)
    print(text, end="", flush=True)
    for analysis in analyses:
        for warning in analysis.warnings:
            print(f"warning: {warning}", file=sys.stderr)
    print(f"\nreport: {args.out}/summary.md, figures in {args.out}/")
    return 0


def write_report(folder: Path, analyses: list[RunAnalysis]) -> tuple[str, list[GainSetRow]]:
    """summary.md, summary.json and the figures of `analyses` (the first the baseline) in
    `folder`; the summary's text and its Table 35.3 rows."""
    rows = gain_set_rows([(a.name, a.gains, a.summary) for a in analyses], [None] * len(analyses))
    text = summary_text(analyses, rows)
    (folder / "summary.md").write_text(text)
    (folder / "summary.json").write_text(json.dumps(summary_record(analyses, rows), indent=2) + "\n")
    from ufmd.report.figures import write_figures  # here: matplotlib only once the numbers are in

    write_figures(folder, analyses)
    return text, rows


def summary_text(analyses: list[RunAnalysis], rows: list[GainSetRow]) -> str:
    lines = ["# Recorded runs: the study's Table 35.3", "",
             f"Over each run's last stretch of RUNNING; the first row ({analyses[0].name}) is the baseline.", "",
             markdown_table(rows, None, first="run"), ""]
    for analysis in analyses:
        meta = analysis.run.meta
        lines += [f"## {analysis.name}", "", f"reference {meta.get('reference', '?')}, {len(analysis.trace.t_s)} samples "
                  f"RUNNING at Ts = {analysis.trace.period_s:g} s; recorded {meta.get('started_utc', '?')} to "
                  f"{meta.get('ended_utc', '?')} on the {meta.get('rig', '?')} rig (model {meta.get('model') or '-'}), "
                  f"ended: {meta.get('end', '?')}", "", "```",
                  metrics.format_summary(analysis.summary), "```", ""]
        lines += [f"- warning: {w}" for w in analysis.warnings] + ([""] if analysis.warnings else [])
    return "\n".join(lines)


def summary_record(analyses: list[RunAnalysis], rows: list[GainSetRow]) -> dict:
    return {"runs": [{"id": a.run.run_id, "path": str(a.run.path), "row": asdict(row), "warnings": list(a.warnings)}
                     for a, row in zip(analyses, rows)]}
