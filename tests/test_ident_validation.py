import math

import numpy as np
import pytest
import scipy.signal

from ufmd.arx import PRESETS, ArxModel
from ufmd.ident.residuals import CorrelationOptions, correlation_test
from ufmd.ident.data import IoRecord
from ufmd.ident.validation import Phases, Split, criteria, fit_percent, validate
from ufmd.reference import prbs


def _record(u, y, source="rec"):
    return IoRecord(np.asarray(u, dtype=float), np.asarray(y, dtype=float), 0.01, source, "u", "y", "test")


def _split(u, y, at):
    return Phases.of(_record(u, y), None, Split(sample=at))


def test_a_split_is_a_fraction_or_a_sample_never_both():
    assert Split().index(1024) == 400
    assert Split.at_fraction("0.25").index(1000) == 250
    assert Split.at_fraction("0.7").index(1000) == 700
    assert Split.at_sample("300").index(1000) == 300
    with pytest.raises(ValueError, match="no validation data"):
        Split(sample=2000).index(1000)
    with pytest.raises(ValueError, match="expected a sample index"):
        Split.at_sample("0.5")
    with pytest.raises(ValueError, match="expected a fraction"):
        Split.at_fraction("half")
    for whole in ("1.0", "1", "400"):  # --split 1.0 used to mean sample 1
        with pytest.raises(ValueError, match=r"a fraction of the record, in \(0, 1\); to split at a sample, use --split-at"):
            Split.at_fraction(whole)
    with pytest.raises(ValueError, match="one of them"):
        Split(sample=3, fraction=0.5)


def test_fit_percent():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, y.mean())) == pytest.approx(0.0)
    assert fit_percent(y, np.array([0.0, np.inf, 0.0, 0.0])) == -math.inf


def test_criteria_in_their_normalised_forms():
    aic, fpe, mdl = criteria(0.01, 100, 4)
    assert aic == pytest.approx(math.log(0.01) + 0.08)
    assert fpe == pytest.approx(0.01 * 1.04 / 0.96)
    assert mdl == pytest.approx(math.log(0.01) + 4 * math.log(100) / 100)


def test_white_residuals_are_unbiased_and_coloured_ones_biased():
    rng = np.random.default_rng(3)
    u, e = rng.standard_normal(600), rng.standard_normal(600)
    white = correlation_test(u, e)
    assert white.band == pytest.approx(1.959964 / math.sqrt(600), rel=1e-6)
    assert white.unbiased and len(white.auto) == 20 and len(white.cross) == 41
    coloured = correlation_test(u, scipy.signal.lfilter([1.0], [1.0, -0.6], e))
    assert not coloured.auto_white and coloured.verdict == "biased"
    leaking = correlation_test(u, e + 0.5 * np.roll(u, 3))
    assert leaking.auto_white and not leaking.cross_uncorrelated
    assert correlation_test(u, e, CorrelationOptions(lags=5, level=0.99)).cross_lags.tolist() == list(range(-5, 6))


def test_missing_residuals_keep_the_lags_in_time_and_the_verdicts():
    """A residual of an output the rig did not measure is NaN: the lagged products with it add
    nothing, the sums are over the residuals there are, and a lag is still a lag in time."""
    rng = np.random.default_rng(3)
    u, e = rng.standard_normal(600), rng.standard_normal(600)
    missing = rng.choice(600, 30, replace=False)
    gappy = e.copy()
    gappy[missing] = np.nan
    white = correlation_test(u, gappy)
    assert white.samples == 570 and white.band == pytest.approx(1.959964 / math.sqrt(570), rel=1e-6)
    assert white.unbiased and np.all(np.isfinite(white.auto)) and np.all(np.isfinite(white.cross))
    leaking = e + 0.5 * np.roll(u, 3)
    leaking[missing] = np.nan
    found = correlation_test(u, leaking)
    assert not found.cross_uncorrelated and found.cross_lags[np.argmax(np.abs(found.cross))] == 3


def test_validation_of_the_true_model_on_its_own_noise_free_data():
    model = PRESETS["paper-fpa2"]
    u = prbs(800, 1.0, 10, seed=0)
    y = model.simulate(u)
    checked = validate(model, _split(u, y, 400))
    assert checked.modelling_mse < 1e-20 and checked.validation_mse < 1e-20
    assert checked.one_step_fit_percent == pytest.approx(100.0)
    assert checked.free_run_fit_percent == pytest.approx(100.0)
    assert checked.stable and checked.max_pole_magnitude == pytest.approx(0.9986, abs=1e-4)
    assert checked.near_unit and checked.stability == "near-unit"  # 0.9986: stable, but not "simply stable"
    assert validate(model, _split(u, y, 400), near_unit_radius=0.999).stability == "stable"


def test_a_separate_validation_record_is_simulated_from_rest_and_judged_whole():
    model = PRESETS["paper-fpa2"]
    u_est, u_val = prbs(600, 1.0, 10, seed=0), prbs(500, 1.0, 7, seed=5)
    phases = Phases.of(_record(u_est, model.simulate(u_est)), _record(u_val, model.simulate(u_val), "val"), Split())
    assert phases.split == 600 and phases.validation_from == 0 and phases.shown.source == "val"
    checked = validate(model, phases)
    assert checked.free_run_fit_percent == pytest.approx(100.0) and checked.validation_mse < 1e-20
    assert checked.correlation.samples == 500 - 2  # one-step residuals from the first full regression row
    other_rate = IoRecord(u_val, model.simulate(u_val), 0.02, "val", "u", "y", "test")
    with pytest.raises(ValueError, match="Ts = 0.02 s, but the estimation record's is 0.01 s"):
        Phases.of(_record(u_est, model.simulate(u_est)), other_rate, Split())


def test_an_unstable_model_diverges_in_free_run_but_predicts_one_step():
    unstable = ArxModel(a=(-2.05, 1.05), b=(0.001, 0.001))
    u = prbs(1000, 1.0, 10, seed=1)
    checked = validate(unstable, _split(u, PRESETS["paper-fpa2"].simulate(u), 400))
    assert not checked.stable and checked.stability == "unstable"
    assert checked.one_step_fit_percent > 90.0
    assert checked.free_run_fit_percent < 0.0
