"""The HAL contract, checked on every implementation in tests/hal_factories.py."""

from __future__ import annotations

import dataclasses
import math

import pytest

from hal_factories import FACTORIES, PERIOD_S
from hal_sim.simhal import SimHal, SimRigConfig
from ufmd.hal import BACKENDS, Hal, HalError, HalOutOfRange, HalTimeout, Sample, backend_class


@pytest.fixture(params=sorted(FACTORIES))
def hal_and_faults(request):
    with FACTORIES[request.param]() as pair:
        yield pair


def test_info_is_coherent(hal_and_faults):
    hal, _ = hal_and_faults
    info = hal.info
    assert info.encoder_counts_per_rev > 0
    assert info.dac_range_volts[0] < info.safe_volts < info.dac_range_volts[1] or info.safe_volts == 0.0
    assert info.dac_resolution_volts > 0
    assert info.accel_range_mps2[0] < info.accel_range_mps2[1]
    assert math.isclose(info.encoder_resolution_rad, 2 * math.pi / info.encoder_counts_per_rev)


def test_read_gives_finite_samples_with_advancing_time(hal_and_faults):
    hal, _ = hal_and_faults
    hal.open()
    samples = [hal.read(k * PERIOD_S) for k in range(5)]
    for s in samples:
        assert isinstance(s, Sample)
        assert math.isfinite(s.hub_angle_rad) and math.isfinite(s.tip_accel_mps2)
    times = [s.t_s for s in samples]
    assert all(b > a for a, b in zip(times, times[1:]))


def test_write_within_range_and_refuse_outside(hal_and_faults):
    hal, _ = hal_and_faults
    hal.open()
    hal.read(0.0)
    lo, hi = hal.info.dac_range_volts
    hal.write(0.5 * hi)
    with pytest.raises(HalOutOfRange):
        hal.write(hi * 2)
    with pytest.raises(HalOutOfRange):
        hal.write(float("nan"))
    with pytest.raises(HalOutOfRange):
        hal.write(lo * 2)


def test_a_positive_voltage_turns_the_hub_positive(hal_and_faults):
    hal, _ = hal_and_faults
    hal.open()
    start = hal.read(0.0).hub_angle_rad
    for k in range(1, 51):
        hal.write(2.0)
        angle = hal.read(k * PERIOD_S).hub_angle_rad
    assert angle > start + 10 * hal.info.encoder_resolution_rad


def test_safe_never_raises_even_closed_or_unopened(hal_and_faults):
    hal, _ = hal_and_faults
    hal.safe()
    hal.open()
    hal.safe()
    hal.close()
    hal.safe()
    hal.close()  # idempotent


def test_timeout_is_a_hal_error_that_says_what_failed(hal_and_faults):
    hal, faults = hal_and_faults
    hal.open()
    hal.read(0.0)
    faults.read_timeout()
    with pytest.raises(HalTimeout) as caught:
        hal.read(PERIOD_S)
    assert isinstance(caught.value, HalError) and str(caught.value)
    faults.clear()


def test_read_after_close_is_an_error(hal_and_faults):
    hal, _ = hal_and_faults
    hal.open()
    hal.close()
    with pytest.raises(HalError):
        hal.read(0.0)


def test_is_a_hal(hal_and_faults):
    assert isinstance(hal_and_faults[0], Hal)


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_every_backend_declares_its_configuration_and_is_built_from_it(name):
    cls = backend_class(name)
    assert issubclass(cls, Hal) and dataclasses.is_dataclass(cls.config_type)
    assert cls.config_type.__dataclass_params__.frozen
    with pytest.raises(TypeError, match=rf"{cls.__name__}.from_config: expected a {cls.config_type.__name__}, got dict"):
        cls.from_config({}, period_s=PERIOD_S)


def test_the_registry_refuses_a_class_that_is_no_backend(monkeypatch):
    monkeypatch.setitem(BACKENDS, "info", ("ufmd.hal", "HalInfo"))
    with pytest.raises(TypeError, match=r"'info': ufmd.hal.HalInfo is not a Hal with a dataclass config_type"):
        backend_class("info")
    with pytest.raises(ValueError, match=r"unknown HAL backend 'comedi'; known: can, info, serial, sim"):
        backend_class("comedi")


def test_the_simulated_rig_runs_up_to_the_cycle_time_it_is_given():
    hal = SimHal(SimRigConfig(), period_s=PERIOD_S)
    hal.open()
    assert hal.read(7.0).t_s == 0.0  # the first read after open() is the plant's time 0
    assert hal.read(7.0 + PERIOD_S).t_s == pytest.approx(PERIOD_S)
    assert hal.read(7.0 + 5 * PERIOD_S).t_s == pytest.approx(5 * PERIOD_S)  # cycles skipped: the plant ran on
    assert hal.read(7.0 + 5 * PERIOD_S).t_s == pytest.approx(5 * PERIOD_S)  # the same cycle again: the same sample
