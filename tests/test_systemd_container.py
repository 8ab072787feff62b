"""The shipped unit under a real systemd (tests/systemd_container.py): it starts, reports READY,
answers on the bus and stops cleanly. About 15 s; skipped where the container cannot run."""

from __future__ import annotations

import re

import pytest

import systemd_container
from systemd_container import CLIENT_OPTIONS, UFMD

pytestmark = pytest.mark.skipif(
    systemd_container.unavailable() is not None, reason=str(systemd_container.unavailable())
)

# Waits are bounded (timeout), and each step prints a marker the test looks for.
SMOKE = f"""
timeout 30 sh -c 'until systemctl is-active -q ufmd || systemctl is-failed -q ufmd; do sleep 0.2; done'
echo "== unit"
systemctl status ufmd --no-pager --lines=0
systemctl show -p Type,ActiveState,SubState,StatusText ufmd
echo "== user"
id ufmd
echo "== ufmd status"
timeout 30 {UFMD} status {CLIENT_OPTIONS}
echo "client exit: $?"
echo "== stop"
timeout 30 systemctl stop ufmd
echo "stop exit: $?"
systemctl show -p ActiveState,Result,ExecMainCode,ExecMainStatus,NRestarts ufmd
echo "== journal"
journalctl -u ufmd --no-pager -o cat
"""


def section(output: str, name: str) -> str:
    match = re.search(rf"^== {name}\n(.*?)(?=^== |\Z)", output, re.M | re.S)
    assert match, f"no section {name!r} in:\n{output}"
    return match.group(1)


def test_the_shipped_unit_runs_answers_and_stops_under_systemd():
    code, output = systemd_container.run(SMOKE, systemd_container.sim_config())
    assert code == 0, output

    unit = section(output, "unit")
    assert "Active: active (running)" in unit, output
    # Type=notify: active only once READY=1 came; STATUS= is the daemon's.
    assert "Type=notify" in unit and "ActiveState=active" in unit, output
    assert re.search(r"^StatusText=RUNNING, \d+ cycles", unit, re.M), output

    assert re.search(r"groups=.*\(ufmd\).*\(dialout\)", section(output, "user")), output

    status = section(output, "ufmd status")
    assert "rig rig1: RUNNING" in status and "client exit: 0" in status, output

    stop = section(output, "stop")
    assert "stop exit: 0" in stop, output
    for line in ("ActiveState=inactive", "Result=success", "ExecMainCode=1", "ExecMainStatus=0", "NRestarts=0"):
        assert re.search(rf"^{line}$", stop, re.M), output  # exited (CLD_EXITED) with status 0, never restarted

    journal = section(output, "journal")
    assert re.search(r"^loop: \d+ cycles, \d+ overruns", journal, re.M), output  # the run's summary
    assert "ufmd: stopped, output safe (0 V)" in journal, output
    assert "Deactivated successfully" in journal, output
