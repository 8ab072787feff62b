"""A start after anything but a clean stop never moves the arm by itself, and says why: the run
record in the state directory, from outside (real daemons, killed, faulted, stopped)."""

from __future__ import annotations

import json
import os
import signal

import pytest

from daemon_process import running_daemon, wait_for
from rig import HALF_RADIAN_JUMP
from ufmd.store import StateStore



def run_record(tmp_path) -> dict:
    return json.loads((tmp_path / "state" / "run.json").read_text())


def test_after_a_clean_stop_autostart_starts(tmp_path):
    with running_daemon(tmp_path) as daemon:
        assert run_record(tmp_path)["end"] == "running"
    assert daemon.proc.returncode == 0 and run_record(tmp_path)["end"] == "clean"
    with running_daemon(tmp_path, state="RUNNING") as daemon:
        pass
    assert "not starting by itself" not in daemon.output()


def test_after_a_kill_the_next_start_stays_idle_and_says_why(tmp_path):
    with running_daemon(tmp_path) as daemon:
        os.kill(daemon.proc.pid, signal.SIGKILL)
        daemon.proc.wait(10)
    with running_daemon(tmp_path, state="IDLE") as daemon, daemon.client() as client:
        status = client.status()
        assert status["state"] == "IDLE" and "did not end: killed, crashed or power lost" in status["last_end"]
        assert client.command("arm")["ok"] and client.command("start")["state"] == "RUNNING"  # an operator may
    assert f"the last run (pid {daemon.proc.pid}" not in daemon.output()  # it names the killed one, not itself
    assert "IDLE, not starting by itself: the last run (pid" in daemon.output()


def test_a_fault_keeps_the_daemon_up_and_the_next_start_idle(tmp_path):
    config = tmp_path / "fault.toml"
    config.write_text('[[sim.faults]]\nkind = "encoder-jump"\nat_s = 3.0\nrad = 0.5\n')
    with running_daemon(tmp_path, "--config", str(config), state="FAULT") as daemon, daemon.client() as client:
        status = client.status()
        assert HALF_RADIAN_JUMP.match(status["fault"]) and status["output_volts"] == 0.0
        assert daemon.proc.poll() is None
    assert daemon.proc.returncode == 1 and run_record(tmp_path)["end"] == "in FAULT"
    assert "ufmd: stopped, output safe (0 V, confirmed by the sim device)" in daemon.output()
    with running_daemon(tmp_path, state="IDLE") as daemon:
        pass
    assert "ended in FAULT: hub angle jumped" in daemon.output()


@pytest.mark.parametrize("text, clean, says", [
    (None, True, "no earlier run recorded"),
    ('{"v": 1, "pid": 7, "started_unix_s": 0, "end": "clean"}', True, "ended cleanly"),
    ('{"v": 1, "pid": 7, "started_unix_s": 0, "end": "running"}', False, "did not end"),
    ('{"v": 1, "pid": 7, "started_unix_s": 0, "end": "in FAULT", "reason": "x"}', False, "ended in FAULT: x"),
    ('{"v": 1, "pid": 7, "started_unix_s": 0, "en', False, "unreadable"),
    ('{"v": 2, "end": "clean"}', False, "unreadable"),
])
def test_the_run_record_says_whether_the_last_end_was_clean(tmp_path, text, clean, says):
    store = StateStore(tmp_path)
    if text is not None:
        store.run_path.write_text(text)
    last = store.last_end()
    assert last.clean is clean and says in last.text


def test_stop_by_command_is_a_clean_end(tmp_path):
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        assert client.command("stop")["state"] == "STOPPED"
        wait_for(lambda: daemon.proc.poll() is not None, 10, "exit after stop")
    assert daemon.proc.returncode == 0 and run_record(tmp_path)["end"] == "clean"


def test_the_last_line_claims_a_safe_output_only_when_the_device_confirms_it():
    from e2e import daemon_config
    from hal_factories import serial_device
    from ufmd.daemon import build_system, confirm_safe

    with serial_device() as device:
        system = build_system(daemon_config("serial", {"port": device.port, "exchange_timeout_s": 0.2}), virtual_time=True)
        hal = system.hal
        hal.open()
        try:
            hal.safe()
            assert confirm_safe(hal, lost=False, cycle_t_s=0.0) == "output safe (0 V, confirmed by the serial device)"
            device.faults.drop_replies()  # the SAFE frame may have gone out; nothing says it was applied
            hal.safe()
            said = confirm_safe(hal, lost=False, cycle_t_s=0.0)
            assert said.startswith("output NOT confirmed safe: HalTimeout")
            assert said.endswith("the device's own watchdog makes it safe 250 ms after the last frame")
            assert "NOT confirmed safe: the device is disconnected" in confirm_safe(hal, lost=True, cycle_t_s=0.0)
        finally:
            hal.close()
