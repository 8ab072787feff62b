"""The figures: drawn by forked workers or in the process, the same files either way; the
signals' units on the axes; no worker left behind when the command fails."""

import multiprocessing
import os

import pytest

from ufmd.arx import PRESETS
from ufmd.ident.data import simulated_record
from ufmd.ident.figure_workers import FigureError, FigureWorkers, figure_jobs
from ufmd.ident.sweep import SweepOptions, run_sweep
from ufmd.reference import prbs


@pytest.fixture(scope="module")
def result():
    record = simulated_record(PRESETS["paper-fpa2"], prbs(600, 1.0, 10, seed=0), seed=0)
    return run_sweep(record, SweepOptions(orders=(2, 3), methods=("ls", "fpa")))


def test_workers_and_the_process_itself_draw_the_same_figures(result, tmp_path):
    names = sorted(job.name for job in figure_jobs(result))
    assert len(names) == 10 and "convergence.png" in names and "fpa_poles.png" in names
    with FigureWorkers(processes=2) as workers:
        forked = workers.write(result, tmp_path / "forked")
    with FigureWorkers(processes=1) as serial:
        here = serial.write(result, tmp_path / "here")
    assert [p.name for p in forked] == [p.name for p in here] == names
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in forked + here)


def test_axes_carry_the_record_s_names_and_units(result):
    from ufmd.ident.figures import figure

    jobs = {job.name: job for job in figure_jobs(result)}
    assert figure(result, jobs["ls_fit.png"]).axes[0].get_ylabel() == "y [rad]"
    assert figure(result, jobs["ls_error.png"]).axes[0].get_ylabel() == "one-step error [rad]"
    assert "near-unit" in figure(result, jobs["ls_poles.png"]).axes[0].get_title()
    assert figure(result, jobs["mse_by_order.png"]).axes[0].get_ylabel() == "one-step validation MSE [rad²]"


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def test_no_drawing_process_outlives_a_failed_command(result, tmp_path):
    with pytest.raises(RuntimeError):
        with FigureWorkers(processes=2):
            (drawing,) = multiprocessing.active_children()  # one: it forks its helper once given the figures
            raise RuntimeError("the sweep failed")
    assert multiprocessing.active_children() == []
    assert _group_gone(drawing.pid)


@pytest.mark.parametrize("failing", ["ls_fit.png", "ls_error.png"])  # drawn by the process, by its helper
def test_a_figure_that_fails_is_an_error_and_leaves_no_process(result, tmp_path, monkeypatch, failing):
    import ufmd.ident.figures

    def broken(*args):
        raise ValueError("no such axis")

    kind = failing.removeprefix("ls_").removesuffix(".png")
    monkeypatch.setitem(ufmd.ident.figures._MODEL_DRAWERS, kind, broken)  # before the fork: the processes inherit it
    with pytest.raises(FigureError, match="no such axis|figure process"):
        with FigureWorkers(processes=2) as workers:
            (drawing,) = multiprocessing.active_children()
            workers.write(result, tmp_path)
    assert multiprocessing.active_children() == []
    assert _group_gone(drawing.pid)
