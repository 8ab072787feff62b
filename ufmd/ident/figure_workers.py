"""Which figures a sweep has, and the processes that draw them (ufmd.ident.figures).

A figure takes a few tenths of a second to draw, most of it in matplotlib, which itself takes
more than half a second to import. So the workers are forked before the sweep starts and import
matplotlib while it runs; the figures are then split between them. This module imports no
matplotlib: the command's own process never pays for it.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from ufmd.ident.sweep import SweepResult, SweepRow
from ufmd.ident.validation import Outputs, outputs

#: Worker processes: the machine's cores, two at most.
MAX_WORKERS = 2
MODEL_FIGURES = ("fit", "error", "residuals", "poles")

@dataclass(frozen=True)
class Job:
    """One figure to draw: its file name, what it shows, and for a model's figure its row and
    outputs (simulated here, so that a worker needs no scipy.signal)."""

    name: str
    kind: str
    row: SweepRow | None = None
    outputs: Outputs | None = None


def figure_jobs(result: SweepResult) -> list[Job]:
    jobs = []
    for choice in result.choices:
        if choice.row is not None:
            found = outputs(choice.row.estimate.model, result.phases.shown)
            jobs += [Job(f"{choice.method}_{kind}.png", kind, choice.row, found) for kind in MODEL_FIGURES]
    if any(m != "ls" for m in result.options.methods):
        jobs.append(Job("convergence.png", "convergence"))
    return jobs + [Job("mse_by_order.png", "mse_by_order")]


class FigureWorkers:
    """A context: the processes are forked at once and ended with it. Where there is no fork
    (not Linux) or one core, the figures are drawn in this process, one after the other."""

    def __init__(self, processes: int | None = None) -> None:
        self._count = processes if processes is not None else min(MAX_WORKERS, os.cpu_count() or 1)
        forkable = "fork" in multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork") if forkable else None
        self._pool = context.Pool(self._count, initializer=_import_figures) if context and self._count > 1 else None

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None) -> None:
        if self._pool is None:
            return
        if kind is None:
            self._pool.close()
        else:
            self._pool.terminate()
        self._pool.join()

    def write(self, result: SweepResult, out: Path) -> list[Path]:
        out.mkdir(parents=True, exist_ok=True)
        jobs = figure_jobs(result)
        if self._pool is None:
            return sorted(_draw(result, out, jobs))
        batches = [jobs[i :: self._count] for i in range(self._count)]
        pending = [self._pool.apply_async(_draw, (result, out, batch)) for batch in batches if batch]
        return sorted(path for done in pending for path in done.get())


def _import_figures() -> None:
    """A worker leaves Ctrl-C to the command, which ends it, and dies at once of SIGTERM (it
    inherited the command's handler, which raises)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    import ufmd.ident.figures  # noqa: F401


def _draw(result: SweepResult, out: Path, jobs: list[Job]) -> list[Path]:
    from ufmd.ident.figures import draw

    return draw(result, out, jobs)
