from __future__ import annotations

import math
import warnings
from fractions import Fraction

import numpy as np
import pytest
import scipy.signal
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hal_sim.plant import ArxPlant
from ufmd.arx import OVERFLOWING_OUTPUT, PAPER_FPA2, ArxModel, ModelError, ModelWarning, load_model, measured_rows, regressors


def stable_models():
    """Random stable ARX models built from poles inside the unit circle."""
    pole = st.floats(-0.95, 0.95)
    return st.builds(
        lambda poles, b, nk: ArxModel(tuple(np.poly(poles)[1:]), tuple(b), nk),
        st.lists(pole, min_size=1, max_size=4),
        st.lists(st.floats(-2, 2), min_size=1, max_size=4),
        st.integers(1, 3),
    )


@settings(max_examples=60, deadline=None)
@given(stable_models(), st.integers(0, 2**32 - 1))
def test_simulation_is_lfilter_and_the_plant_steps_the_same(model, seed):
    u = np.random.default_rng(seed).normal(size=200)
    expected = scipy.signal.lfilter(np.r_[np.zeros(model.nk), model.b], np.r_[1.0, model.a], u)
    np.testing.assert_allclose(model.simulate(u), expected, rtol=1e-10, atol=1e-12)
    plant = ArxPlant(model)
    stepped = [0.0] + [plant.step(x) for x in u[:-1]]
    np.testing.assert_allclose(stepped, expected, rtol=1e-9, atol=1e-9)


SMALLEST_SUBNORMAL = Fraction(2) ** -1074


def misses_of_the_difference_equation(model: ArxModel, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """At each sample, |y(k) + sum a_i y(k-i) - sum b_j u(k-nk-j+1)| in exact arithmetic, in
    units of the rounding of the equation's terms (eps times the sum of their sizes, and the
    smallest subnormal for each term that underflows): what rounding alone can explain is a few
    units (the sample-by-sample recursion misses by less than one)."""
    a, b = [Fraction(v) for v in model.a], [Fraction(v) for v in model.b]
    ys, us = [Fraction(v) for v in y.tolist()], [Fraction(v) for v in u.tolist()]
    units = np.zeros(len(y))
    for k in range(len(y)):
        terms = [ys[k]] + [a_i * ys[k - i] for i, a_i in enumerate(a, 1) if k - i >= 0]
        inputs = [b_j * us[k - model.nk - j] for j, b_j in enumerate(b) if k - model.nk - j >= 0]
        unit = np.finfo(float).eps * sum(abs(t) for t in terms + inputs) + len(terms + inputs) * SMALLEST_SUBNORMAL
        units[k] = float(abs(sum(terms) - sum(inputs)) / unit)
    return units


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1.2, 1.2), min_size=1, max_size=10),
    st.lists(st.floats(-2, 2), min_size=1, max_size=10),
    st.integers(0, 3),
    st.sampled_from([1, 2, 127, 128, 129, 700]),
    st.integers(0, 2**32 - 1),
)
@example(poles=[1.0, 1.0, 1.0], b=[1.0], nk=0, samples=700, seed=0)
@example(poles=[1.0] * 5, b=[1.0], nk=1, samples=700, seed=0)
@example(poles=[1.2] * 10, b=[1.0, -0.5], nk=1, samples=700, seed=0)
@example(poles=[0.9986, 0.9264], b=[0.0003741, 0.0007799], nk=1, samples=700, seed=0)
@example(poles=[3.0, -2.9, 2.5], b=[1.0], nk=1, samples=700, seed=0)
def test_a_free_run_meets_its_difference_equation_to_rounding_for_any_order(poles, b, nk, samples, seed):
    """Poles up to 1.2 (unstable and repeated ones included; the last example's overflow), na up
    to 10, lengths on either side of the free run's block: every sample meets the ARX equation
    as closely as the recursion scipy.signal.lfilter runs does, until the output is too large
    to mean more than "unstable". (Where clustered poles make the output ill-conditioned, no
    method's output is close to the exact one; this is the property such methods share.)"""
    model = ArxModel(tuple(np.real(np.poly(poles))[1:]), tuple(b), nk)
    u = np.random.default_rng(seed).normal(size=samples)
    y = model.simulate(u)
    finite = np.isfinite(y)
    end = samples if finite.all() else int(np.argmin(finite))
    if end < samples:
        assert np.max(np.abs(y[:end])) > OVERFLOWING_OUTPUT and not finite[end:].any()
    units_allowed = model.na + model.nb + 4
    assert np.max(misses_of_the_difference_equation(model, u[:end], y[:end]), initial=0.0) <= units_allowed


def test_a_free_run_of_the_rigs_near_unit_pole_model_over_a_long_record_is_lfilter():
    u = np.random.default_rng(3).normal(size=20_000)
    expected = scipy.signal.lfilter(PAPER_FPA2.numerator, PAPER_FPA2.denominator, u)
    np.testing.assert_allclose(PAPER_FPA2.simulate(u), expected, rtol=1e-9, atol=1e-9 * np.max(np.abs(expected)))


def test_a_free_run_takes_one_signal():
    with pytest.raises(ModelError, match="one input signal"):
        PAPER_FPA2.simulate(np.zeros((3, 2)))


def test_difference_equation_by_hand():
    m = ArxModel(a=(-0.5, 0.1), b=(2.0, 1.0), nk=1)
    u = np.array([1.0, 0.0, 0.0, 0.0])
    y = m.simulate(u)
    # y(k) = 0.5 y(k-1) - 0.1 y(k-2) + 2 u(k-1) + u(k-2)
    assert y[0] == 0.0
    assert y[1] == 2.0
    assert math.isclose(y[2], 0.5 * 2.0 + 1.0)
    assert math.isclose(y[3], 0.5 * y[2] - 0.1 * y[1])


def test_one_step_prediction_of_noise_free_data_is_exact():
    m = PAPER_FPA2
    u = np.random.default_rng(1).normal(size=300)
    y = m.simulate(u)
    np.testing.assert_allclose(m.predict(u, y), y, atol=1e-12)
    phi = regressors(u, y, m.na, m.nb, m.nk)
    np.testing.assert_allclose(phi @ m.parameters, y, atol=1e-12)


def test_paper_fpa2_poles_as_in_design():
    mags = sorted(abs(p) for p in PAPER_FPA2.poles())
    assert mags == pytest.approx([0.9264, 0.9986], abs=5e-5)
    assert PAPER_FPA2.is_stable()


def test_loading_the_preset_warns_that_rounding_decides_stability():
    with pytest.warns(ModelWarning, match="printed digits"):
        load_model("paper-fpa2")


def test_the_papers_csa3_model_as_printed_loads_with_the_warning_that_it_is_unstable():
    with pytest.warns(ModelWarning, match=r"preset 'paper-csa3': model is UNSTABLE: pole magnitudes"):
        model = load_model("paper-csa3")
    assert sorted(abs(p) for p in model.poles()) == pytest.approx([0.151, 1.357, 1.357], abs=5e-4)
    assert (model.na, model.nb) == (3, 3) and not model.is_stable()


def test_an_unstable_model_file_warns_with_pole_magnitudes(tmp_path):
    path = tmp_path / "m.toml"
    ArxModel(a=(-2.5, 1.2), b=(1.0,), name="bad").save(path)
    with pytest.warns(ModelWarning, match=r"UNSTABLE: pole magnitudes 1\.8521, 0\.6479"):
        load_model(path)


def test_toml_round_trip_is_exact(tmp_path):
    m = ArxModel(a=(-1.925, 0.9251, 1e-17), b=(0.0003741, 0.0007799), nk=2, ts_s=0.002, name='x "y"')
    path = tmp_path / "m.toml"
    m.save(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        back = load_model(path)
    assert back == m


@pytest.mark.parametrize(
    "text, match",
    [
        ("a = [1.0]\nts_s = 0.01\n", "missing key 'b'"),
        ("a = [1.0]\nb = [1.0]\nts_s = -1\n", "ts_s = -1"),
        ("a = [1.0]\nb = ['x']\nts_s = 0.01\n", "b = "),
        ("a = [1.0]\nb = [1.0]\nts_s = 0.01\ncolor = 1\n", "unknown key"),
        ("a = [nan]\nb = [1.0]\nts_s = 0.01\n", "finite"),
        ("a = [1.0\n", "not valid TOML"),
    ],
)
def test_bad_model_files_are_refused_with_the_reason(text, match):
    with pytest.raises(ModelError, match=match):
        ArxModel.from_toml(text, "m.toml")


def test_unknown_preset_or_missing_file():
    with pytest.raises(ModelError, match="neither a preset"):
        load_model("paper-nope")


THIRD_ORDER = ArxModel(a=tuple(np.poly([0.95, 0.8, 0.6])[1:]), b=(0.001, 0.0005), ts_s=0.01)  # nb < na


@pytest.mark.parametrize("m", [PAPER_FPA2, THIRD_ORDER], ids=["paper-fpa2", "arx(3,2)"])
def test_zoh_resampling_matches_the_plant_seen_at_the_new_rate(m):
    """Resampling 10 ms → 5 ms → 10 ms returns the model; and a step response sampled at 5 ms
    agrees with the 10 ms one at the common instants."""
    half = m.resampled(0.005)
    back = half.resampled(0.01)
    np.testing.assert_allclose(back.a, m.a, atol=1e-9)
    np.testing.assert_allclose(back.b, m.b + (0.0,) * (back.nb - m.nb), atol=1e-9)  # resampled: nb = na
    y10 = m.simulate(np.ones(100))
    y5 = half.simulate(np.ones(200))
    np.testing.assert_allclose(y5[::2], y10, rtol=1e-6, atol=1e-9)


def test_resampling_refuses_what_has_no_zoh_equivalent():
    with pytest.raises(ModelError, match="no real continuous-time"):
        ArxModel(a=(0.5,), b=(1.0,)).resampled(0.005)  # pole at -0.5
    with pytest.raises(ModelError, match="nb > na"):
        ArxModel(a=(-0.5,), b=(1.0, 1.0)).resampled(0.005)
    with pytest.raises(ModelError, match="whole number"):
        ArxModel(a=(-0.5,), b=(1.0,), nk=2, ts_s=0.01).resampled(0.003)


def test_the_measured_rows_leave_out_each_row_that_needs_an_unmeasured_output():
    y = np.arange(12, dtype=float)
    y[6] = np.nan
    rows = measured_rows(y, na=2, nb=3, nk=1)
    # from regression_start (3: u(k-3) is the oldest input) on, but not row 6 (y(6) itself) nor
    # rows 7 and 8 (y(6) is their first and second lag)
    assert np.flatnonzero(rows).tolist() == [3, 4, 5, 9, 10, 11]
    assert measured_rows(y[:2], na=2, nb=3, nk=1).tolist() == [False, False]
