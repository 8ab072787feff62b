from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ufmd.pid import NonFiniteInput, Pid, PidConfig, PidGains

PERIOD_S = 0.01
gains_st = st.builds(PidGains, st.floats(0, 20), st.floats(0, 20), st.floats(0, 5))
signal_st = st.lists(st.floats(-1, 1), min_size=5, max_size=80)


def test_proportional_only_is_kp_times_error():
    pid = Pid(PidGains(2.0, 0.0, 0.0), PidConfig(), PERIOD_S)
    assert pid.update(0.3, 0.1) == pytest.approx(0.4)


def test_integral_accumulates_ki_h_e_from_the_next_sample():
    pid = Pid(PidGains(0.0, 10.0, 0.0), PidConfig(anti_windup="none"), PERIOD_S)
    assert pid.update(1.0, 0.0) == 0.0
    assert pid.update(1.0, 0.0) == pytest.approx(10.0 * PERIOD_S)
    assert pid.update(1.0, 0.0) == pytest.approx(2 * 10.0 * PERIOD_S)


def test_unfiltered_derivative_on_error_is_a_backward_difference():
    pid = Pid(PidGains(0.0, 0.0, 1.0), PidConfig(derivative_filter_s=0.0, derivative_on="error"), PERIOD_S)
    pid.update(0.0, 0.0)
    assert pid.update(0.0, -0.01) == pytest.approx(0.01 / PERIOD_S)


@settings(max_examples=80, deadline=None)
@given(gains_st, st.floats(-1, 1), st.floats(0.01, 1), signal_st)
def test_derivative_on_measurement_gives_no_kick_on_a_reference_step(gains, y, step, ys):
    cfg = PidConfig(derivative_on="measurement", output_min_volts=-1e6, output_max_volts=1e6)
    a, b = Pid(gains, cfg, PERIOD_S), Pid(gains, cfg, PERIOD_S)
    for v in ys:
        a.update(0.0, v)
        b.update(0.0, v)
    # The same measurement, the reference stepped: the output moves by Kp·step alone.
    assert b.update(step, y) - a.update(0.0, y) == pytest.approx(gains.kp * step, abs=1e-9)


@settings(max_examples=80, deadline=None)
@given(gains_st, st.sampled_from(["back-calculation", "clamp"]), st.floats(0.5, 5))
def test_anti_windup_bounds_the_integral_under_saturation(gains, mode, limit):
    """A plant that never responds, the output pinned at its limit for 20 s: the integral stays
    within a bound, where without anti-windup it grows without end."""
    cfg = PidConfig(anti_windup=mode, output_min_volts=-limit, output_max_volts=limit)
    pid = Pid(gains, cfg, PERIOD_S)
    for _ in range(2000):
        u = pid.update(1.0, 0.0)
        assert -limit <= u <= limit
    # Back-calculation settles where Ki·e = (v - u)/Tt; clamping stops integrating.
    bound = limit + gains.kp + gains.ki * cfg.tracking_time_s + gains.ki * PERIOD_S + 1e-9
    assert abs(pid.integral_volts) <= bound


def test_without_anti_windup_the_integral_winds_up():
    pid = Pid(PidGains(1.0, 5.0, 0.0), PidConfig(anti_windup="none", output_max_volts=1.0), PERIOD_S)
    for _ in range(2000):
        pid.update(1.0, 0.0)
    assert pid.integral_volts > 90


@settings(max_examples=80, deadline=None)
@given(gains_st, gains_st, signal_st, st.floats(-1, 1))
def test_a_gain_change_is_bumpless(old, new, ys, y_now):
    """Changing the gains between two samples does not move the output, for the same input."""
    cfg = PidConfig(output_min_volts=-1e6, output_max_volts=1e6)
    changed, kept = Pid(old, cfg, PERIOD_S), Pid(old, cfg, PERIOD_S)
    for v in ys:
        changed.update(0.3, v)
        kept.update(0.3, v)
    changed.set_gains(new)
    # Same r and y as the last sample: what the old gains would output now, the new ones do too.
    last = ys[-1]
    assert changed.update(0.3, last) == pytest.approx(kept.update(0.3, last), abs=1e-9)


def test_non_finite_input_is_refused_and_leaves_the_state_alone():
    pid = Pid(PidGains(1.0, 1.0, 0.1), PidConfig(), PERIOD_S)
    pid.update(0.3, 0.0)
    before = pid.update(0.3, 0.01)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(NonFiniteInput):
            pid.update(0.3, bad)
        with pytest.raises(NonFiniteInput):
            pid.update(bad, 0.0)
    twin = Pid(PidGains(1.0, 1.0, 0.1), PidConfig(), PERIOD_S)
    twin.update(0.3, 0.0)
    twin.update(0.3, 0.01)
    assert pid.update(0.3, 0.02) == twin.update(0.3, 0.02)
    assert math.isfinite(before)


def test_reset_forgets_everything():
    pid = Pid(PidGains(1.0, 5.0, 0.5), PidConfig(), PERIOD_S)
    for _ in range(50):
        pid.update(1.0, 0.0)
    pid.reset()
    fresh = Pid(PidGains(1.0, 5.0, 0.5), PidConfig(), PERIOD_S)
    assert pid.update(0.2, 0.1) == fresh.update(0.2, 0.1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"derivative_filter_s": -1}, "derivative_filter_s"),
        ({"anti_windup": "magic"}, "anti_windup"),
        ({"derivative_on": "both"}, "derivative_on"),
        ({"output_min_volts": 1, "output_max_volts": 0}, "output_min_volts"),
    ],
)
def test_bad_pid_config_says_which_setting(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PidConfig(**kwargs)


def test_gains_must_be_finite():
    with pytest.raises(ValueError, match="kp"):
        PidGains(math.nan, 1, 1)


@settings(max_examples=80, deadline=None)
@given(gains_st, st.sampled_from(["back-calculation", "clamp", "none"]), st.floats(0.1, 5), signal_st, signal_st)
def test_the_terms_sum_to_the_output_before_clipping_and_saturated_says_it_was_clipped(gains, mode, limit, rs, ys):
    cfg = PidConfig(anti_windup=mode, output_min_volts=-limit, output_max_volts=limit)
    pid = Pid(gains, cfg, PERIOD_S)
    for r, y in zip(rs, ys):
        integral = pid.integral_volts
        u = pid.update(r, y)
        total = pid.p_volts + pid.i_volts + pid.d_volts
        assert pid.i_volts == integral and pid.p_volts == gains.kp * (r - y)
        assert u == min(max(total, -limit), limit)
        assert pid.saturated == (not -limit <= total <= limit)
