"""The rig's step functions at their edges, run as the simulated rig runs them (Python) and as the
tuner runs them (compiled by numba): the two must agree to the bit, edges included."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ufmd.arx import ArxModel, ModelError
from ufmd.rig_model import (
    accel_reading,
    arx_coefficients,
    arx_history_lengths,
    arx_step,
    dac_law,
    dac_output_volts,
    encoder_angle_rad,
)


COMPILED = {f: numba.njit(f) for f in (encoder_angle_rad, accel_reading, dac_output_volts, arx_step)}


def both(function):
    """The function as SimHal calls it and as the tuner compiles it."""
    return pytest.mark.parametrize("step", [function, COMPILED[function]], ids=["python", "numba"])


@both(encoder_angle_rad)
@pytest.mark.parametrize(
    "theta_rad, expected_rad",
    [
        (0.5, 0.5),  # a whole count (2 counts at 4 counts/rad) reads exactly
        (0.125, 0.0),  # half a count: to the even count
        (0.375, 0.5),
        (-0.375, -0.5),
        (math.nextafter(0.125, 1.0), 0.25),  # just past half a count: the next count
        (0.6, 0.5),
    ],
)
def test_the_encoder_reads_the_nearest_count(step, theta_rad, expected_rad):
    assert step(theta_rad, 4.0) == expected_rad


@both(encoder_angle_rad)
def test_an_ideal_encoder_reads_the_true_angle(step):
    assert step(0.123456789, 0.0) == 0.123456789


@both(accel_reading)
@pytest.mark.parametrize(
    "accel_mps2, expected",
    [
        (49.9, (49.9, False)),
        (50.0, (50.0, True)),  # the end of the range is saturated
        (-50.0, (-50.0, True)),
        (80.0, (50.0, True)),  # beyond it reads the end
        (-1e9, (-50.0, True)),
    ],
)
def test_the_accelerometer_saturates_at_its_range(step, accel_mps2, expected):
    assert step(accel_mps2, 50.0) == expected


@both(accel_reading)
def test_an_accelerometer_without_a_range_never_saturates_and_nan_passes_to_the_checks(step):
    assert step(1e300, math.inf) == (1e300, False)
    reading, saturated = step(math.nan, 50.0)
    assert math.isnan(reading) and not saturated


DAC12 = dac_law((-10.0, 10.0), 12)


@both(dac_output_volts)
@pytest.mark.parametrize(
    "volts, expected",
    [
        (0.0, 0.0),  # 0 V is a code
        (-10.0, -10.0),  # the bottom code
        (10.0, 10.0 - 20.0 / 4096),  # the top of the range is the top code
        (-12.0, -10.0),  # beyond the range: clipped
        (12.0, 10.0 - 20.0 / 4096),
        (20.0 / 4096 * 0.5, 0.0),  # half a step: to the even code
        (20.0 / 4096 * 1.5, 20.0 / 4096 * 2),
        (20.0 / 4096 * 0.5 + 1e-9, 20.0 / 4096),  # just past half a step: the next code
    ],
)
def test_the_dac_puts_out_its_nearest_code_within_its_range(step, volts, expected):
    assert step(DAC12, volts) == expected


@both(dac_output_volts)
def test_an_ideal_dac_only_saturates(step):
    ideal = dac_law((-10.0, 10.0), 0)
    assert (step(ideal, 1.2345678), step(ideal, -11.0), step(ideal, 11.0)) == (1.2345678, -10.0, 10.0)


@both(dac_output_volts)
def test_a_one_bit_dac_has_two_codes(step):
    one_bit = dac_law((-10.0, 10.0), 1)
    assert [step(one_bit, v) for v in (-10.0, -5.1, -4.9, 3.0, 10.0)] == [-10.0, -10.0, 0.0, 0.0, 0.0]


def test_dac_law_of_the_simulated_rig():
    assert DAC12 == (-10.0, 10.0, 20.0 / 4096, 4095)


models = st.builds(
    lambda a, b, nk: ArxModel(tuple(a), tuple(b), nk),
    st.lists(st.floats(-0.5, 0.5), min_size=0, max_size=4),
    st.lists(st.floats(-2, 2), min_size=1, max_size=4),
    st.integers(1, 3),
)


@settings(max_examples=40, deadline=None)
@given(models, st.integers(0, 2**32 - 1))
def test_the_arx_step_is_the_models_simulation_on_lists_and_compiled_on_arrays(model, seed):
    u = np.random.default_rng(seed).normal(size=50)
    expected = model.simulate(u)
    c = arx_coefficients(model)
    y_length, u_length = arx_history_lengths(model)
    y_list, u_list = [0.0] * y_length, [0.0] * u_length
    stepped = [0.0] + [arx_step(c, y_list, u_list, float(x)) for x in u[:-1]]
    np.testing.assert_allclose(stepped, expected, rtol=1e-9, atol=1e-9)
    compiled_c = type(c)(np.array(c.neg_a, dtype=float), np.array(c.b), c.first_u)
    y_array, u_array = np.zeros(y_length), np.zeros(u_length)
    compiled = [0.0] + [COMPILED[arx_step](compiled_c, y_array, u_array, x) for x in u[:-1]]
    assert compiled == stepped  # to the bit
    assert list(u_array) == u_list and list(y_array) == y_list  # the histories moved on alike


def test_the_arx_step_by_hand_and_its_histories_newest_first():
    c = arx_coefficients(ArxModel(a=(-0.5, 0.1), b=(2.0, 1.0), nk=2))
    y, u = [0.0, 0.0], [0.0, 0.0, 0.0]
    assert arx_step(c, y, u, 1.0) == 0.0  # nk = 2: u(k) acts two samples on
    assert arx_step(c, y, u, 0.0) == 2.0
    assert u == [0.0, 1.0, 0.0] and y == [2.0, 0.0]
    assert arx_step(c, y, u, 0.0) == 0.5 * 2.0 + 1.0


def test_a_plant_without_delay_is_refused():
    with pytest.raises(ModelError, match="nk >= 1"):
        arx_coefficients(ArxModel(a=(-0.5,), b=(1.0,), nk=0))
