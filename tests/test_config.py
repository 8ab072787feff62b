from __future__ import annotations

from pathlib import Path

import pytest

from ufmd import config as config_mod
from ufmd.config import Config, ConfigError
from ufmd.daemon import build_system

REPO = Path(__file__).resolve().parents[1]


def test_the_shipped_example_is_the_defaults():
    """It documents every key with its default, and install.sh makes it /etc/ufmd/ufmd.toml."""
    assert config_mod.load(REPO / "systemd" / "ufmd-sim.toml") == Config()


@pytest.mark.parametrize(
    "text, expected",
    [
        ("[loop]\nperiod_s = 'fast'\n", "f.toml: [loop] period_s = 'fast': expected a number"),
        ("[loop]\nperiod_s = 0\n", "f.toml: [loop]: period_s = 0.0: expected 1e-5 .. 1.0 s"),
        ("[loop]\nperiode_s = 0.01\n", "f.toml: [loop]: unknown key(s) periode_s; known:"),
        ("[loop]\noverrun_policy = 'wait'\n", "f.toml: [loop] overrun_policy = 'wait': expected one of 'skip', 'catch-up'"),
        ("[gains]\nkp = nan\n", "f.toml: [gains] kp = nan: expected a finite number"),
        ("[gains]\nkp = true\n", "f.toml: [gains] kp = True: expected a number"),
        ("[pid]\nanti_windup = 'magic'\n", "f.toml: [pid] anti_windup = 'magic': expected one of 'back-calculation', 'clamp', 'none'"),
        ("[safety]\nstale_cycles = 2.5\n", "f.toml: [safety] stale_cycles = 2.5: expected an integer"),
        ("[sim]\ndac_range_volts = [10.0]\n", "f.toml: [sim] dac_range_volts = [10.0]: expected a list of 2 values"),
        ("[sim.flex]\ndamping_ratio = -1.0\n", "f.toml: [sim] flex (table): damping_ratio = -1.0: expected >= 0"),
        ("[sim.disturbance]\nentry = 'tip'\n", "f.toml: [sim] disturbance (table): disturbance entry = 'tip'"),
        ("[sim]\nmodel = 3\n", "f.toml: [sim] model = 3: expected a string"),
        ("[hal]\nbackend = 'usb'\n", "f.toml: [hal] backend = 'usb': unknown HAL backend 'usb'"),
        ("[reference]\nkind = 'zigzag'\n", "f.toml: [reference]: kind = 'zigzag': expected one of"),
        ("[pidd]\nkp = 1\n", "f.toml: unknown section(s) [pidd]"),
        ("[loop\n", "f.toml: not valid TOML"),
        ("loop = 3\n", "f.toml: [loop]: expected a table"),
        ("[gains]\nkp = 500.0\nki = 1.0\nkd = 0.1\n", "f.toml: [gains] kp = 500.0 outside the allowed [2, 7] of [gain_bounds]"),
        ("[gains]\nkp = 5.0\n", "f.toml: [gains]: missing key(s) kd, ki"),
        ("[gain_bounds]\nkp = [5.0, 1.0]\n", "f.toml: [gain_bounds]: kp = [5.0, 1.0]: expected [min, max]"),
        ("[bus]\nrig_id = 'a/b'\n", "f.toml: [bus]: rig_id = 'a/b': expected a non-empty name"),
        ("[bus]\nlisten = 'tcp/127.0.0.1:7447'\n", "f.toml: [bus] listen = 'tcp/127.0.0.1:7447': expected a list"),
        ("[rt]\nfifo_priority = 120\n", "f.toml: [rt]: fifo_priority = 120: expected 0 (off) .. 99"),
        ("[rt]\ncpus = [1, 1]\n", "f.toml: [rt]: cpus = [1, 1]: expected distinct CPU numbers >= 0"),
        ("[rt]\ngc_policy = 'never'\n", "f.toml: [rt] gc_policy = 'never': expected one of 'slack', 'default'"),
        ("[rt]\nprefault_heap_bytes = -1\n", "f.toml: [rt]: prefault_heap_bytes = -1: expected >= 0"),
    ],
)
def test_errors_name_the_file_the_key_the_value_and_what_was_expected(text, expected):
    with pytest.raises(ConfigError) as caught:
        config_mod.parse(text, "f.toml")
    assert expected in str(caught.value)


def test_pid_limits_beyond_the_dac_are_refused_at_start():
    cfg = config_mod.parse("[pid]\noutput_max_volts = 12.0\n", "f.toml")
    with pytest.raises(ConfigError, match=r"f.toml: \[pid\] output limits \[-5.0, 12.0\] V exceed the DAC range"):
        build_system(cfg, virtual_time=True)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: cannot read: No such file"):
        config_mod.load(tmp_path / "nope.toml")
