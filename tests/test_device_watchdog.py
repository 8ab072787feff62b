"""The emulated board's own watchdog makes its output safe when the daemon driving it is killed
with SIGKILL: no SAFE frame, no close(), the process just stops sending.

Serial only: the daemon is a process of its own here, and python-can's virtual bus does not
reach across processes. The CAN node's watchdog is shown on a host that falls silent in the
same process (test_daq_drivers.py), which is what the node sees of a killed daemon.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

from conditions import wait_until
from e2e import daemon_toml
from hal_factories import serial_device
from hal_sim.daq_device import DeviceConfig

#: Far above this shared machine's stalls (up to ~0.1 s), so that the daemon runs until it is killed.
WATCHDOG_S = 1.0
EXCHANGE_TIMEOUT_S = 0.5
# A sine reference keeps the motor driven (a step would settle to ~0 V); the daemon runs in real
# time against a board whose rig runs on the wall clock, as on the real rig.
REFERENCE = '\n[reference]\nkind = "sine"\namplitude_rad = 0.3\nfrequency_hz = 0.5\n'


def test_the_boards_watchdog_makes_its_output_safe_when_the_daemon_is_killed(tmp_path):
    with serial_device(DeviceConfig(clock="wall")) as device:
        config = tmp_path / "serial.toml"
        link = {"port": device.port, "exchange_timeout_s": EXCHANGE_TIMEOUT_S, "watchdog_s": WATCHDOG_S}
        config.write_text(daemon_toml("serial", link, str(tmp_path / "state")) + REFERENCE + "\n[bus]\nenabled = false\n")
        stderr = (tmp_path / "stderr").open("w+")
        daemon = subprocess.Popen(
            [sys.executable, "-m", "ufmd", "run", "--config", str(config)],
            stdout=subprocess.DEVNULL, stderr=stderr,
        )
        try:
            wait_until(
                lambda: daemon.poll() is not None or (device.daq.driving and abs(device.daq.applied_volts) > 0.1),
                60.0, "the daemon drives the motor",
            )
            assert daemon.poll() is None, f"the daemon exited: {(tmp_path / 'stderr').read_text()}"
            assert device.daq.watchdog_trips == 0
            os.kill(daemon.pid, signal.SIGKILL)
            daemon.wait(10.0)
            wait_until(lambda: device.daq.watchdog_trips == 1, 5.0, "the board's watchdog tripped")
            assert device.daq.output_is_safe and device.daq.applied_volts == 0.0
            assert not device.daq.driving
        finally:
            if daemon.poll() is None:
                daemon.kill()
                daemon.wait(10.0)
            stderr.close()
