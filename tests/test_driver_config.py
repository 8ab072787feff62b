"""The drivers are chosen and configured by name from the daemon's TOML file; bad tables are
refused with where and why."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.can_daq import CanDaq
from drivers.serial_daq import SerialDaq
from e2e import daemon_config
from ufmd.config import ConfigError, backend_config, load
from ufmd.daemon import build_system

SYSTEMD = Path(__file__).resolve().parents[1] / "systemd"


@pytest.mark.parametrize("name, backend, cls", [("ufmd-serial.toml", "serial", SerialDaq), ("ufmd-can.toml", "can", CanDaq)])
def test_the_example_configurations_parse_and_pick_their_driver(name, backend, cls):
    config = load(SYSTEMD / name)
    assert config.hal.backend == backend
    hal = cls.from_config(backend_config(config), period_s=config.loop.period_s)
    assert hal.info.name == backend and hal.info.dac_range_volts == (-10.0, 10.0)
    assert hal.exchange_timeout_s == 0.0075  # unset: 3/4 of the loop period


@pytest.mark.parametrize(
    "backend, table, message",
    [
        ("serial", {}, r"\[serial\]: port: expected the device's path"),
        ("serial", {"port": "/dev/x", "parity": "N"}, r"\[serial\]: unknown key\(s\) parity"),
        ("serial", {"port": "/dev/x", "watchdog_s": 0.0}, r"watchdog_s = 0.0: expected 0.001 .. 65.535 s"),
        ("can", {"node_id": 200}, r"\[can\]: node_id = 200: expected 1..127"),
        ("can", {"ranges": {"dac_range_volts": [10.0, -10.0]}}, r"dac_range_volts = \(10.0, -10.0\): expected \(min, max\)"),
        ("serial", {"port": "/dev/x", "dac_bits": 12}, r"\[serial\]: unknown key\(s\) dac_bits; known: .*ranges"),
        ("serial", {"port": "/dev/x", "ranges": {"dac_bits": 18}}, r"\[serial\]: ranges: dac_bits = 18: the protocols carry 1..16-bit"),
        ("serial", {"port": "/dev/x", "ranges": {"dac_range_volts": [-10.0, 40.0]}}, r"the protocols carry -32.768 .. 32.767 V"),
        ("can", {"ranges": {"dac_range_volts": [-40.0, 10.0]}}, r"the protocols carry -32.768 .. 32.767 V"),
    ],
)
def test_bad_driver_tables_are_refused_with_where_and_why(backend, table, message):
    with pytest.raises(ConfigError, match=message):
        daemon_config(backend, table)


def test_a_watchdog_shorter_than_two_periods_is_refused_at_start_up():
    config = daemon_config("serial", {"port": "/dev/x", "watchdog_s": 0.015})
    with pytest.raises(ConfigError, match=r"\[serial\] watchdog_s = 0.015 s is shorter than two loop periods"):
        build_system(config, virtual_time=True)
