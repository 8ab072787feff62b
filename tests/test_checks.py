"""Each of the supervisor's checks trips exactly at its condition, the same in the daemon (Python)
and in the tuner (compiled by numba); and each is defined once, in ufmd.checks."""

from __future__ import annotations

import math

import numba
import pytest

from ufmd.checks import (
    FAULT_ACCEL_NOT_FINITE,
    FAULT_ACCEL_SATURATED,
    FAULT_ANGLE_LIMIT,
    FAULT_ANGLE_NOT_FINITE,
    FAULT_ENCODER,
    FAULT_JUMP,
    FAULT_NONE,
    FAULT_STALE,
    FAULT_STUCK,
    SafetyConfig,
    check_sample,
    describe_fault,
    sample_limits,
)

# Round binary numbers, so that each edge is exact: 16 rad/s, two counts of 0.125 rad of slack.
CONFIG = SafetyConfig(hub_angle_min_rad=-10.0, hub_angle_max_rad=10.0, max_hub_speed_rad_s=16.0,
                      stuck_s=0.1875, stuck_min_volts=1.0, stale_cycles=2)
LIMITS = sample_limits(CONFIG, 0.125, (-50.0, 50.0), 0.0625)  # stuck after 3 samples
FRESH = (math.nan, math.nan, 0, 0)  # no sample yet


STEPS = {"python": check_sample, "numba": numba.njit(check_sample)}  # as the daemon runs it, as the tuner does


@pytest.fixture(params=list(STEPS))
def check(request):
    """check(history, t_s, angle, accel=0, encoder_fault=False, saturated=False, volts=0) -> (fault, history)"""
    step = STEPS[request.param]

    def run(history, t_s, angle_rad, accel_mps2=0.0, encoder_fault=False, accel_saturated=False, volts=0.0):
        fault, *after = step(LIMITS, *history, t_s, angle_rad, accel_mps2, encoder_fault, accel_saturated, volts)
        return fault, tuple(after)

    return run


def test_a_good_first_sample_starts_the_history(check):
    assert check(FRESH, 0.5, 0.25) == (FAULT_NONE, (0.25, 0.5, 0, 0))


@pytest.mark.parametrize(
    "sample, fault",
    [
        (dict(angle_rad=math.nan), FAULT_ANGLE_NOT_FINITE),
        (dict(angle_rad=math.inf), FAULT_ANGLE_NOT_FINITE),
        (dict(accel_mps2=-math.inf), FAULT_ACCEL_NOT_FINITE),
        (dict(accel_mps2=math.nan, encoder_fault=True), FAULT_ACCEL_NOT_FINITE),  # in order: the first failed
        (dict(encoder_fault=True, accel_mps2=50.0), FAULT_ENCODER),
        (dict(accel_saturated=True), FAULT_ACCEL_SATURATED),  # the device's flag alone
        (dict(accel_mps2=50.0), FAULT_ACCEL_SATURATED),  # the end of the range is saturated
        (dict(accel_mps2=-50.0), FAULT_ACCEL_SATURATED),
        (dict(angle_rad=math.nextafter(10.0, 11.0)), FAULT_ANGLE_LIMIT),
        (dict(angle_rad=math.nextafter(-10.0, -11.0)), FAULT_ANGLE_LIMIT),
    ],
)
def test_each_check_of_the_sample_alone_trips_and_leaves_the_history(check, sample, fault):
    history = (0.0, 0.0, 1, 1)
    args = {"angle_rad": 0.0, **sample}
    assert check(history, 0.0625, **args) == (fault, history)


@pytest.mark.parametrize("angle_rad, accel_mps2", [(10.0, 0.0), (-10.0, 0.0), (0.0, math.nextafter(50.0, 0.0))])
def test_the_ends_of_the_limits_are_inside_and_the_accelerometer_short_of_its_range(check, angle_rad, accel_mps2):
    assert check(FRESH, 0.0, angle_rad, accel_mps2)[0] == FAULT_NONE


@pytest.mark.parametrize(
    "elapsed_s, limit_rad",
    [
        (0.0625, 16.0 * 0.0625 + 0.25),  # a period: the fastest the hub turns in it, and the slack
        (0.5, 16.0 * 0.5 + 0.25),  # a late sample is allowed the motion of its delay
        (-0.25, 0.25),  # a clock that went back allows the slack only
    ],
)
def test_a_jump_is_more_than_the_speed_times_the_samples_own_elapsed_time_plus_the_slack(check, elapsed_s, limit_rad):
    history = (0.0, 1.0, 0, 0)
    for sign in (1.0, -1.0):
        assert check(history, 1.0 + elapsed_s, sign * limit_rad)[0] in (FAULT_NONE, FAULT_STALE)
        fault, after = check(history, 1.0 + elapsed_s, sign * math.nextafter(limit_rad, 10.0))
        assert fault == FAULT_JUMP and after == (sign * math.nextafter(limit_rad, 10.0), 1.0, 0, 0)


def test_the_first_sample_is_never_a_jump(check):
    assert check(FRESH, 1.0, 9.0)[0] == FAULT_NONE


def test_a_stuck_encoder_is_the_angle_unchanged_for_stuck_cycles_while_driven_hard(check):
    history = check(FRESH, 0.0, 0.5)[1]
    for k, expected in ((1, FAULT_NONE), (2, FAULT_NONE), (3, FAULT_STUCK)):
        fault, history = check(history, k * 0.0625, 0.5, volts=-1.0)  # |output| at the minimum
        assert fault == expected and history[2] == k


def test_the_stuck_count_restarts_when_the_angle_moves_or_the_output_is_below_the_minimum(check):
    history = (0.5, 0.0, 2, 0)
    assert check(history, 0.0625, 0.5, volts=math.nextafter(1.0, 0.0)) == (FAULT_NONE, (0.5, 0.0625, 0, 0))
    assert check(history, 0.0625, 0.625, volts=5.0) == (FAULT_NONE, (0.625, 0.0625, 0, 0))


def test_a_stale_sample_is_its_time_not_advancing_for_stale_cycles(check):
    history = check(FRESH, 1.0, 0.0)[1]
    fault, history = check(history, 1.0, 0.0)
    assert fault == FAULT_NONE and history == (0.0, 1.0, 0, 1)
    fault, history = check(history, 0.5, 0.0)  # back in time is not advancing either
    assert fault == FAULT_STALE and history == (0.0, 1.0, 0, 2)
    assert check((0.0, 1.0, 0, 1), 1.0625, 0.0) == (FAULT_NONE, (0.0, 1.0625, 0, 0))  # it advanced


@pytest.mark.parametrize(
    "fault, words",
    [
        (FAULT_ANGLE_NOT_FINITE, "hub angle not finite (nan)"),
        (FAULT_ACCEL_NOT_FINITE, "tip acceleration not finite (inf)"),
        (FAULT_ENCODER, "the device reports an encoder fault"),
        (FAULT_ACCEL_SATURATED, "accelerometer saturated (inf m/s^2)"),
        (FAULT_ANGLE_LIMIT, "hub angle nan rad outside [-10.0, 10.0] rad"),
        (FAULT_JUMP, "hub angle jumped +nan rad in 62.5 ms (faster than 16 rad/s, beyond 0.25 rad of encoder slack)"),
        (FAULT_STUCK, "encoder stuck: hub angle unchanged for 3 cycles at >= 1.0 V"),
        (FAULT_STALE, "sample stale: time 1.0625 s not advancing for 2 cycles"),
    ],
)
def test_each_fault_has_its_words(fault, words):
    assert describe_fault(fault, LIMITS, 0.5, 1.0, 3, 2, 1.0625, math.nan, math.inf) == words


def test_motion_while_the_samples_time_stands_is_called_a_stale_sample_not_a_jump():
    """No time passed between the two samples, so any motion beyond the slack trips the jump
    check: its words name the clock that stopped (an arm that moves keeps the stale check's
    count from ever being reached)."""
    assert describe_fault(FAULT_JUMP, LIMITS, 0.5, 1.0, 0, 1, 1.0, 0.875, 0.0) == (
        "sample stale: time 1.0 s not advancing while the hub angle moved +0.3750 rad (beyond 0.25 rad of encoder slack)"
    )


def test_a_code_that_is_no_fault_has_no_words():
    with pytest.raises(ValueError, match="fault code 99"):
        describe_fault(99, LIMITS, 0.0, 0.0, 0, 0, 0.0, 0.0, 0.0)
