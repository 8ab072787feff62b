"""The order sweep on the real DaISy robot-arm record and on the simulated rig."""

import numpy as np
import pytest

from conftest import TEST_DATA
from ufmd.arx import PRESETS
from ufmd.ident import report
from ufmd.ident.data import load, simulated_record
from ufmd.ident.sweep import SweepOptions, choose_best, run_sweep
from ufmd.reference import prbs


@pytest.fixture(scope="module")
def daisy_sweeps():
    dat = run_sweep(load(TEST_DATA / "robot_arm.dat", ts_s=0.01))
    mat = run_sweep(load(TEST_DATA / "robot_arm_dat.mat", ts_s=0.01))
    return dat, mat


def _table(result):
    return [{k: v for k, v in report.row_fields(r).items() if k != "elapsed_s"} for r in result.rows]


def test_the_sweep_gives_the_same_table_from_the_dat_and_the_mat_file(daisy_sweeps):
    dat, mat = daisy_sweeps
    assert len(dat.rows) == 27
    assert _table(dat) == _table(mat)
    assert [c.reason for c in dat.choices] == [c.reason for c in mat.choices]


def test_the_report_flags_unstable_least_squares_models_with_a_high_one_step_fit(daisy_sweeps):
    dat, _ = daisy_sweeps
    flagged = [r for r in dat.rows_of("ls") if any(n.startswith("UNSTABLE although") for n in r.notes)]
    assert flagged, "DaISy 96-009 has orders whose LS model is unstable with a one-step fit above 98 %"
    for row in flagged:
        assert not row.validation.stable and row.validation.one_step_fit_percent > 98.0
    text = report.markdown(dat)
    for row in flagged:
        assert f"ARX({row.order}): UNSTABLE although its one-step fit is" in text


def test_the_best_model_is_never_unstable_and_says_why(daisy_sweeps):
    dat, _ = daisy_sweeps
    for choice in dat.choices:
        assert choice.row is not None and choice.row.validation.stable
        unstable = [r.order for r in dat.rows_of(choice.method) if not r.validation.stable]
        assert "lowest validation MSE" in choice.reason
        assert all(str(order) in choice.reason.split("excluded as unstable")[1] for order in unstable)
        best_stable = min(r.validation.validation_mse for r in dat.rows_of(choice.method) if r.validation.stable)
        assert choice.row.validation.validation_mse == best_stable


def test_least_squares_is_the_floor_of_every_search(daisy_sweeps):
    dat, _ = daisy_sweeps
    for row in dat.rows:
        assert row.estimate.modelling_mse >= row.estimate.least_squares_mse * (1 - 1e-12)
        assert row.estimate.modelling_mse >= row.estimate.box_optimum_mse * (1 - 1e-9) or row.method == "ls"


def test_no_stable_model_means_no_choice():
    dat = run_sweep(load(TEST_DATA / "robot_arm.dat", ts_s=0.01), SweepOptions(orders=(5,), methods=("ls",)))
    choice = choose_best(dat.rows, "ls")
    assert choice.row is None and "no stable model" in choice.reason


def test_the_simulated_rig_sweep_recovers_its_order_two_model():
    record = simulated_record(PRESETS["paper-fpa2"], prbs(1000, 1.0, 10, seed=0), seed=0)
    result = run_sweep(record, SweepOptions(orders=(2, 3)))
    for method in ("ls", "csa", "fpa"):
        two = result.rows_of(method)[0]
        assert two.validation.stable
        assert two.estimate.modelling_mse <= 1.01 * two.estimate.least_squares_mse
        assert two.validation.free_run_fit_percent > 80.0


def test_searches_are_reproducible_and_seeded_per_order_and_method():
    record = load(TEST_DATA / "robot_arm.dat", ts_s=0.01)
    options = SweepOptions(orders=(3, 4), methods=("csa", "fpa"))
    a, b = run_sweep(record, options), run_sweep(record, options)
    assert [r.estimate.model for r in a.rows] == [r.estimate.model for r in b.rows]
    assert len({r.seed for r in a.rows}) == 4
    other = run_sweep(record, SweepOptions(orders=(3, 4), methods=("fpa",)))
    np.testing.assert_array_equal(other.rows[0].estimate.model.parameters, a.rows_of("fpa")[0].estimate.model.parameters)
