"""End to end: the daemon drives the serial and the CAN driver against their emulated devices
and tracks the paper's bang-bang reference as it does on the simulated rig.

Tolerance. The devices run in lockstep (one model sample per read request) and the daemon in
virtual time, so the emulated plant sees the same DAC codes at the same model samples as the
simulated rig does, and the driver turns the same encoder counts into the same angles (its
scaling is the simulator's arithmetic). Nothing on the path to the hub angle differs; only the
accelerometer is requantised to 16 bits, and it is not in the control law. So the expected
difference is zero, and the tolerance is the resolution of the printed summary: 0.01 points of
overshoot, and half a unit in the third significant digit of the steady-state error.
"""

from __future__ import annotations

import io
import subprocess
import sys
import warnings

import numpy as np
import pytest

from conditions import wait_until
from e2e import daemon_config, daemon_toml, printed_segments
from hal_factories import can_device, serial_device
from ufmd.arx import ModelWarning
from ufmd.config import Config
from ufmd.daemon import RunOptions, build_system, run

DURATION_S = 21.0
#: Virtual time makes the wall-clock deadline irrelevant to the result; a generous one keeps a
#: busy machine from failing the run.
LINK = {"exchange_timeout_s": 0.5, "watchdog_s": 2.0}


@pytest.fixture(scope="module")
def simulated_rig():
    out = io.StringIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        assert run(Config(), RunOptions(duration_s=DURATION_S, virtual_time=True), out) == 0
    rows = printed_segments(out.getvalue())
    assert len(rows) == 4 and rows[1].overshoot_percent > 1.0  # the bang-bang's four segments
    return rows


def _assert_same_tracking(rows, reference):
    assert [(r.start_s, r.end_s, r.target_rad) for r in rows] == [(r.start_s, r.end_s, r.target_rad) for r in reference]
    for row, ref in zip(rows, reference):
        if ref.overshoot_percent is None:
            assert row.overshoot_percent is None
        else:
            assert row.overshoot_percent == pytest.approx(ref.overshoot_percent, abs=0.01)
        assert row.steady_state_error_rad == pytest.approx(ref.steady_state_error_rad, rel=5e-3, abs=1e-9)


def test_the_daemon_in_a_subprocess_on_the_serial_board_tracks_like_the_simulated_rig(simulated_rig, tmp_path):
    with serial_device() as device:
        config_file = tmp_path / "serial.toml"
        config_file.write_text(daemon_toml("serial", {"port": device.port, **LINK}))
        result = subprocess.run(
            [sys.executable, "-m", "ufmd", "run", "--config", str(config_file), "--duration", str(DURATION_S),
             "--virtual-time"],
            capture_output=True, text=True, timeout=120,
        )
        wait_until(lambda: device.daq.output_is_safe, 2.0, "the board's output is safe after the daemon's exit")
    assert result.returncode == 0, result.stderr
    assert "ufmd: serial rig" in result.stdout
    _assert_same_tracking(printed_segments(result.stdout), simulated_rig)
    assert device.daq.reads == round(DURATION_S / 0.01) + 1  # and one read that confirms the output safe


def test_the_daemon_on_the_can_node_tracks_like_the_simulated_rig(simulated_rig):
    with can_device() as device:
        config = daemon_config("can", {"interface": "virtual", "channel": device.channel, **LINK})
        out = io.StringIO()
        assert run(config, RunOptions(duration_s=DURATION_S, virtual_time=True), out) == 0
        wait_until(lambda: device.daq.output_is_safe, 2.0, "the node's output is safe after the daemon's exit")
    assert "ufmd: can rig" in out.getvalue()
    _assert_same_tracking(printed_segments(out.getvalue()), simulated_rig)
    assert device.daq.reads == round(DURATION_S / 0.01) + 1  # and one read that confirms the output safe


def _trajectory(config: Config, cycles: int) -> dict[str, np.ndarray]:
    """The daemon's loop, as `ufmd run --virtual-time` composes it, for `cycles` cycles."""
    system = build_system(config, virtual_time=True)
    loop = system.loop
    system.hal.open()
    try:
        loop.arm_and_start()
        loop.run(system.clock, lambda: False, cycles)
    finally:
        system.hal.close()
    return loop.telemetry.since(0)


def test_the_hub_angle_and_output_are_those_of_the_simulated_rig_to_the_last_bit():
    """What the tolerance above rests on: the closed loop is the simulated rig's, sample for sample."""
    cycles = 400  # through the first step of the reference and its overshoot
    simulated = _trajectory(Config(), cycles)
    with serial_device() as device:
        emulated = _trajectory(daemon_config("serial", {"port": device.port, **LINK}), cycles)
    assert np.ptp(simulated["y_rad"]) > 0.3
    for name in ("y_rad", "u_volts", "r_rad"):
        assert np.array_equal(emulated[name], simulated[name], equal_nan=True), name
