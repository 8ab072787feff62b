"""Which figures a sweep has, and the processes that draw them (ufmd.ident.figures).

A figure takes a tenth of a second or more to draw, most of it in matplotlib, which itself takes
more than half a second to import. So one process is forked before the sweep starts and imports
matplotlib while the sweep runs; once given the figures, it forks again, and the two split them
with matplotlib imported once. This module imports no matplotlib: the command's own process
never pays for it.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType

from ufmd.ident.sweep import SweepResult, SweepRow
from ufmd.ident.validation import Outputs, outputs
from ufmd.interrupts import interrupts_held

#: Drawing processes: the machine's cores, two at most.
MAX_WORKERS = 2
MODEL_FIGURES = ("fit", "error", "residuals", "poles")


@dataclass(frozen=True)
class Job:
    """One figure to draw: its file name, what it shows, and for a model's figure its row and
    outputs (simulated here, once, for the drawing processes)."""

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


class FigureError(RuntimeError):
    """A figure could not be drawn; the text has the drawing process's traceback."""


class FigureWorkers:
    """A context: the drawing process is forked at once and ended with it, its helper with it (it
    leads their process group). Where there is no fork (not Linux) or one core, the figures are
    drawn in this process, one after the other."""

    def __init__(self, processes: int | None = None) -> None:
        self._count = processes if processes is not None else min(MAX_WORKERS, os.cpu_count() or 1)
        self._process: multiprocessing.process.BaseProcess | None = None
        if "fork" in multiprocessing.get_all_start_methods() and self._count > 1:
            context = multiprocessing.get_context("fork")
            self._connection, theirs = context.Pipe()
            self._process = context.Process(target=_serve, args=(theirs, self._connection, self._count), daemon=True)
            with interrupts_held():
                self._process.start()
            theirs.close()
            os.setpgid(self._process.pid, self._process.pid)  # here too: a kill must not find it still in ours

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None) -> None:
        if self._process is None:
            return
        self._connection.close()  # an idle drawing process ends on it
        if kind is not None and self._process.pid is not None:
            try:
                os.killpg(self._process.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        self._process.join()

    def write(self, result: SweepResult, out: Path) -> list[Path]:
        out.mkdir(parents=True, exist_ok=True)
        jobs = figure_jobs(result)
        if self._process is None:
            return sorted(_draw(result, out, jobs))
        self._connection.send((result, out, jobs))
        done, value = self._connection.recv()
        if not done:
            raise FigureError(value)
        return sorted(value)


def _serve(connection: Connection, commands_end: Connection, count: int) -> None:
    """The drawing process: matplotlib imported while the sweep runs, then one batch of figures
    drawn here and the others in forked helpers. It leaves Ctrl-C to the command, which ends
    it, and dies at once of SIGTERM (whatever handler it inherited from the command)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.setpgid(0, 0)
    commands_end.close()  # the fork copied it: the command closing its own must end the recv below
    import ufmd.ident.figures  # noqa: F401

    try:
        result, out, jobs = connection.recv()
    except EOFError:  # the command ended without figures (an error, an interrupt)
        return
    batches = [jobs[i::count] for i in range(count)]
    helpers = [_fork_drawing(result, out, batch) for batch in batches[1:] if batch]
    try:
        paths, error = _draw(result, out, batches[0]), ""
    except Exception:
        paths, error = [], traceback.format_exc()
    failed = [pid for pid in helpers if os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) != 0]
    if failed and not error:
        error = f"{len(failed)} figure process(es) failed; their traceback is on stderr"
    if error:
        connection.send((False, error))
        return
    connection.send((True, paths + [out / job.name for batch in batches[1:] for job in batch]))


def _fork_drawing(result: SweepResult, out: Path, jobs: list[Job]) -> int:
    pid = os.fork()
    if pid:
        return pid
    code = 0
    try:
        _draw(result, out, jobs)
    except BaseException:
        traceback.print_exc(file=sys.stderr)
        code = 1
    finally:
        os._exit(code)


def _draw(result: SweepResult, out: Path, jobs: list[Job]) -> list[Path]:
    from ufmd.ident.figures import draw

    return draw(result, out, jobs)
