"""`ufmd sim-device serial|can` run standalone, as a lab would start them."""

from __future__ import annotations

import select
import signal
import subprocess
import sys
import time

from drivers.serial_daq import SerialDaq
from hal_factories import PERIOD_S, serial_config

UFMD = [sys.executable, "-m", "ufmd"]


def _sim_device(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(UFMD + ["sim-device", *args], capture_output=True, text=True, timeout=60.0)


def _first_line(process: subprocess.Popen, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([process.stdout], [], [], deadline - time.monotonic())
        if ready:
            return process.stdout.readline()
    raise AssertionError(f"no line from {process.args} within {timeout_s} s")


def test_a_standalone_serial_board_serves_a_driver_and_stops_on_sigterm(tmp_path):
    link = tmp_path / "ufm-daq"
    board = subprocess.Popen(
        UFMD + ["sim-device", "serial", "--lockstep", "--link", str(link)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        ready = _first_line(board, 30.0)
        assert ready.startswith("ufmd sim-device: serial DAQ on /dev/pts/") and "clock lockstep" in ready
        hal = SerialDaq(serial_config(str(link)), period_s=PERIOD_S)
        hal.open()
        for k in range(20):
            hal.read(k * PERIOD_S)
            hal.write(1.0)
        assert hal.read(20 * PERIOD_S).hub_angle_rad > 0.0
        hal.close()
        board.send_signal(signal.SIGTERM)
        out, _ = board.communicate(timeout=10.0)
    finally:
        if board.poll() is None:
            board.kill()
            board.communicate(timeout=10.0)
    assert board.returncode == 0
    assert "21 reads, 20 commands" in out
    assert not link.exists()  # the board removed its link


def test_a_standalone_can_node_says_what_the_virtual_bus_reaches():
    result = _sim_device("can", "--duration", "0.2")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("ufmd sim-device: CAN DAQ node 1 on virtual:ufm, clock wall")
    assert "virtual bus reaches this process only" in result.stderr


def test_a_bad_device_configuration_is_refused_with_where_and_why(tmp_path):
    config = tmp_path / "device.toml"
    config.write_text("[device]\nencoder_bits = 40\n")
    result = _sim_device("serial", "--config", str(config))
    assert result.returncode == 2
    assert f"{config}: [device]: encoder_bits = 40: expected 2..32" in result.stderr


def test_a_link_path_that_is_taken_is_refused(tmp_path):
    taken = tmp_path / "ufm-daq"
    taken.write_text("not a link")
    result = _sim_device("serial", "--link", str(taken))
    assert result.returncode == 2
    assert f"cannot make the link {taken}: File exists" in result.stderr
    assert taken.read_text() == "not a link"
