"""The order sweep on the real DaISy robot-arm record and on the simulated rig."""

from dataclasses import replace

import numpy as np
import pytest

from conftest import TEST_DATA
from ufmd.arx import PRESETS, ArxModel
from ufmd.ident import report
from ufmd.cli import main
from ufmd.ident.data import Selection, load, simulated_record
from ufmd.ident.sweep import SweepOptions, choose_best, run_sweep
from ufmd.ident.validation import Split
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


def test_the_best_model_is_chosen_on_its_free_run_fit_never_unstable_and_says_why(daisy_sweeps):
    dat, _ = daisy_sweeps
    tolerance = SweepOptions().parsimony_percent
    for choice in dat.choices:
        best = choice.row
        assert best is not None and best.validation.stable
        stable = [r for r in dat.rows_of(choice.method) if r.validation.stable]
        top = max(r.validation.free_run_fit_percent for r in stable)
        assert best.validation.free_run_fit_percent >= top - tolerance
        as_good = [r for r in stable if r.validation.free_run_fit_percent >= top - tolerance]
        if not best.validation.correlation.unbiased:
            assert best.order == min(r.order for r in as_good)  # parsimony
        assert choice.reason.startswith(f"{best.structure.label}: free-run fit ")
        unstable = [r.order for r in dat.rows_of(choice.method) if not r.validation.stable]
        assert all(str(order) in choice.reason.split("excluded as unstable")[1] for order in unstable)


def test_the_reason_names_the_study_s_choice_when_it_differs_and_flags_a_near_unit_pole(daisy_sweeps):
    dat, _ = daisy_sweeps
    for choice in dat.choices:
        rows = dat.rows_of(choice.method)
        study = min(rows, key=lambda r: (r.validation.validation_mse, r.order))
        said = f"the study's criterion, the lowest one-step validation MSE, would pick {study.structure.label}"
        assert (said in choice.reason) == (study is not choice.row)
        assert ("near-unit pole" in choice.reason) == choice.row.validation.near_unit


def _unstable_plant_record():
    plant = ArxModel(a=(-(1.01 + 0.9), 1.01 * 0.9), b=(0.01, 0.005), ts_s=0.01)  # a pole at 1.01
    u = prbs(300, 1.0, 5, seed=2)
    return simulated_record(plant, u, noise_fraction=1e-4, seed=1)


def test_an_unstable_plant_gets_no_model_unless_unstable_ones_are_allowed():
    record = _unstable_plant_record()
    refused = run_sweep(record, SweepOptions(orders=(2,), methods=("ls",), split=Split(sample=200)))
    assert refused.choices[0].row is None and "--allow-unstable" in refused.choices[0].reason
    kept = run_sweep(record, SweepOptions(orders=(2, 3), methods=("ls",), split=Split(sample=200), allow_unstable=True))
    choice = kept.choices[0]
    assert choice.row is not None and choice.row.order == 2 and not choice.row.validation.stable
    assert "one-step fit" in choice.reason and "kept as asked (--allow-unstable)" in choice.reason
    np.testing.assert_allclose(choice.row.estimate.model.a, (-1.91, 0.909), atol=1e-3)


def test_closed_loop_data_get_a_warning_and_open_loop_data_none(tmp_path):
    run = tmp_path / "run.csv"  # the README's tracking run: the PID closes the loop on the simulated rig
    assert main(["run", "--sim", "--duration", "21", "--virtual-time", "--record", str(run)]) == 0
    closed = run_sweep(load(run, Selection(input="u_volts", output="y_rad")), SweepOptions(orders=(2,), methods=("ls",)))
    assert closed.record.loop == "closed"
    assert closed.feedback is not None and closed.feedback.feedback
    (warning,) = closed.warnings
    assert warning.startswith(f"closed-loop data ({run}: a ufmd recording with a reference (r_rad): the PID closed the "
                              "loop; the input depends on earlier noise (input vs earlier residuals of least squares")
    record = simulated_record(PRESETS["paper-fpa2"], prbs(2000, 1.0, 10, seed=0), seed=0)
    opened = run_sweep(record, SweepOptions(orders=(2,), methods=("ls",)))
    assert opened.feedback is not None and not opened.feedback.feedback and opened.warnings == ()
    said = run_sweep(replace(record, loop="closed", loop_origin="the record says loop = closed (line 2)"),
                     SweepOptions(orders=(2,), methods=("ls",)))
    assert len(said.warnings) == 1
    assert said.warnings[0].startswith(f"closed-loop data ({record.source}: the record says loop = closed (line 2)): ")


def test_a_separate_validation_record_validates_every_row():
    model = PRESETS["paper-fpa2"]
    estimation = simulated_record(model, prbs(800, 1.0, 10, seed=0), seed=0)
    validation = simulated_record(model, prbs(600, 1.0, 13, seed=9), seed=9, source="validation run")
    result = run_sweep(estimation, SweepOptions(orders=(2, 3), methods=("ls",)), validation=validation)
    assert result.split == 800 and result.phases.shown is validation
    assert result.choices[0].row.validation.free_run_fit_percent > 95.0
    assert "validation on validation run (600 samples)" in report.terminal_text(result)


def test_least_squares_is_the_floor_of_every_search(daisy_sweeps):
    dat, _ = daisy_sweeps
    for row in dat.rows:
        assert row.estimate.modelling_mse >= row.estimate.least_squares_mse * (1 - 1e-12)
        assert row.estimate.modelling_mse >= row.estimate.box_optimum_mse * (1 - 1e-9) or row.method == "ls"


def test_no_stable_model_means_no_choice():
    dat = run_sweep(load(TEST_DATA / "robot_arm.dat", ts_s=0.01), SweepOptions(orders=(5,), methods=("ls",)))
    choice = choose_best(dat.rows, "ls")
    assert choice.row is None and "no stable model" in choice.reason and "--allow-unstable" in choice.reason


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
