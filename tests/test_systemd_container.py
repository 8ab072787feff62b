"""The shipped unit under a real systemd (tests/systemd_container.py), in one container boot:

1. with autostart and a fault scheduled on the simulated rig's clock, the unit starts, runs,
   meets the fault and stays active in FAULT with the output safe, never restarted and never
   RUNNING again by itself; a start is refused; `cmd reset` brings it to IDLE, where it stays
   until `cmd arm` and `cmd start`;
2. a clean `systemctl stop`, then a start without the fault: RUNNING at once (the last end was
   clean, autostart is on);
3. the loop stalled (SIGSTOP) past WatchdogSec: systemd kills and restarts it, and it comes up
   IDLE although autostart is on, saying why;
4. the hardening holds: the daemon has the unit's two capabilities (those of them the
   container has: CAP_SYS_NICE) and no other, and a probe run with
   the unit's own sandbox (an ExecStartPost= added by a drop-in, tests/unit_probe.py) writes its
   state directory but nowhere else the file modes would allow, and cannot open a packet
   socket (its connection to a listening non-loopback address goes through: systemd in this
   container does not attach the BPF filter of IPAddressDeny=, whose setting alone is checked);
5. a clean stop, with the summary and the confirmed safe output in the journal.

About 40 s; skipped where the container cannot run."""

from __future__ import annotations

import re

import pytest

import systemd_container
from rig import HALF_RADIAN_JUMP
from systemd_container import CLIENT_OPTIONS, UFMD

pytestmark = pytest.mark.skipif(
    systemd_container.unavailable() is not None, reason=str(systemd_container.unavailable())
)

AUTOSTART = {r"^autostart = false": "autostart = true"}
FAULT_AT_S = 3.0
SCHEDULED_FAULT = f'\n[[sim.faults]]\nkind = "encoder-jump"\nat_s = {FAULT_AT_S}\nrad = 0.5\n'

#: An address of the container's loopback interface that is not a loopback address, with a
#: listener: only the unit's IPAddressAllow=localhost can keep the daemon's processes from it.
PROBE_HOST, PROBE_PORT = "10.99.0.1", 7000
#: The unit's CapabilityBoundingSet=: CAP_IPC_LOCK (14) and CAP_SYS_NICE (23).
UNIT_CAPABILITIES = (1 << 14) | (1 << 23)

# Every wait is bounded; each step prints a marker the test looks for.
CHECK = f"""
set -u
C="{CLIENT_OPTIONS}"
st() {{ {UFMD} status $C --json 2>/dev/null | sed -n 's/^  "state": "\\([A-Z]*\\)".*/\\1/p'; }}
until_state() {{ i=0; while [ $i -lt 100 ]; do [ "$(st)" = "$1" ] && return 0; sleep 0.2; i=$((i+1)); done; return 1; }}
prop() {{ systemctl show -p "$1" --value ufmd; }}
timeout 30 sh -c 'until systemctl is-active -q ufmd || systemctl is-failed -q ufmd; do sleep 0.2; done'
echo "== boot"
systemctl show -p Type,ActiveState,StatusText ufmd
echo "state $(st)"
echo "== fault"
until_state FAULT && echo "latched"
pid=$(prop MainPID)
sleep 5
echo "5 s later: state $(st), pid $pid -> $(prop MainPID), restarts $(prop NRestarts), $(prop ActiveState)"
{UFMD} status $C --json | grep -E '^  "(fault|output_volts)"'
{UFMD} cmd start $C; echo "start exit: $?"
echo "== reset"
{UFMD} cmd reset $C; echo "reset exit: $?"
sleep 3
echo "3 s after reset: state $(st)"
{UFMD} cmd arm $C && {UFMD} cmd start $C
echo "armed and started: state $(st)"
echo "== clean stop"
timeout 30 systemctl stop ufmd
echo "stopped: $(prop Result) $(prop ExecMainStatus)"
cat /var/lib/ufmd/run.json; echo
echo "== start after a clean stop"
cp /etc/ufmd/plain.toml /etc/ufmd/ufmd.toml
timeout 30 systemctl start ufmd
until_state RUNNING && echo "running by itself"
echo "== watchdog"
pid=$(prop MainPID)
kill -STOP $pid
timeout 30 sh -c 'until [ "$(systemctl show -p NRestarts --value ufmd)" = 1 ] && systemctl is-active -q ufmd; do sleep 0.2; done'
echo "restarts $(prop NRestarts), pid $pid -> $(prop MainPID), $(prop ActiveState)"
sleep 2
echo "after the restart: state $(st)"
echo "== hardening"
grep -E '^Cap(Prm|Eff|Bnd|Amb):' /proc/$(prop MainPID)/status
echo "container $(grep -E '^CapBnd:' /proc/1/status)"
mkdir -p /var/ufmd-open && chmod 1777 /var/ufmd-open
ip addr add {PROBE_HOST}/32 dev lo
/usr/bin/python3 -c 'import pathlib, socket, time
s = socket.create_server(("{PROBE_HOST}", {PROBE_PORT})); pathlib.Path("/run/probe-listening").touch(); time.sleep(60)' &
listener=$!
timeout 10 sh -c 'until [ -e /run/probe-listening ]; do sleep 0.1; done'
mkdir -p /etc/systemd/system/ufmd.service.d
cat > /etc/systemd/system/ufmd.service.d/probe.conf <<'END'
[Service]
ExecStartPost=/opt/ufmd/venv/bin/python /opt/ufmd/src/tests/unit_probe.py /var/ufmd-open {PROBE_HOST}:{PROBE_PORT}
END
systemctl daemon-reload
timeout 30 systemctl restart ufmd
echo "restarted with the probe: $(prop ActiveState)"
journalctl -u ufmd --no-pager -o cat | grep '^probe:'
systemctl show -p IPAddressDeny,IPAddressAllow ufmd
kill $listener
rm /etc/systemd/system/ufmd.service.d/probe.conf
systemctl daemon-reload
echo "== stop"
timeout 30 systemctl stop ufmd
echo "stop exit: $? $(prop Result) $(prop ExecMainStatus)"
echo "== journal"
journalctl -u ufmd --no-pager -o cat
"""


def section(output: str, name: str) -> str:
    match = re.search(rf"^== {name}\n(.*?)(?=^== |\Z)", output, re.M | re.S)
    assert match, f"no section {name!r} in:\n{output}"
    return match.group(1)


def test_the_shipped_unit_latches_faults_restarts_idle_and_stops_cleanly_under_systemd():
    code, output = systemd_container.run(
        CHECK,
        systemd_container.sim_config(AUTOSTART, SCHEDULED_FAULT),
        timeout_s=150.0,
        plain=systemd_container.sim_config(AUTOSTART),
    )
    assert code == 0, output

    boot = section(output, "boot")
    assert "Type=notify" in boot and "ActiveState=active" in boot, output  # active only after READY=1
    assert re.search(r"^StatusText=RUNNING, \d+ cycles", boot, re.M) and "state RUNNING" in boot, output

    fault = section(output, "fault")
    assert "latched" in fault, output
    later = re.search(r"5 s later: state (\w+), pid (\d+) -> (\d+), restarts (\d+), (\w+)", fault)
    assert later and later.group(1) == "FAULT" and later.group(2) == later.group(3), output
    assert later.group(4) == "0" and later.group(5) == "active", output
    assert re.search('"fault": "' + HALF_RADIAN_JUMP.pattern, fault) and '"output_volts": 0.0' in fault, output
    assert "start exit: 1" in fault, output  # refused in FAULT

    reset = section(output, "reset")
    assert "reset exit: 0" in reset and "3 s after reset: state IDLE" in reset, output
    assert "armed and started: state RUNNING" in reset, output

    clean = section(output, "clean stop")
    assert "stopped: success 0" in clean and '"end": "clean"' in clean, output
    assert "running by itself" in section(output, "start after a clean stop"), output

    watchdog = section(output, "watchdog")
    restarted = re.search(r"restarts (\d+), pid (\d+) -> (\d+), (\w+)", watchdog)
    assert restarted and restarted.group(1) == "1" and restarted.group(2) != restarted.group(3), output
    assert "after the restart: state IDLE" in watchdog, output

    hardening = section(output, "hardening")
    # The container itself lacks CAP_IPC_LOCK (tests/systemd_container.py): the daemon has what
    # the unit grants and the container has, and nothing else.
    container = re.search(r"^container CapBnd:\s+([0-9a-f]+)$", hardening, re.M)
    assert container, output
    expected = f"{UNIT_CAPABILITIES & int(container.group(1), 16):016x}"
    for capabilities in ("CapPrm", "CapEff", "CapBnd", "CapAmb"):
        assert re.search(rf"^{capabilities}:\s+{expected}$", hardening, re.M), output
    assert "restarted with the probe: active" in hardening, output
    assert "probe: write /var/lib/ufmd: allowed" in hardening, output  # the state directory
    assert "probe: write /var/ufmd-open: refused (EROFS)" in hardening, output  # ProtectSystem=strict
    # IPAddressDeny= is a cgroup BPF filter, which systemd inside this container does not attach:
    # the probe's connection goes through here, so only the unit's setting is checked.
    ip_lists = dict(re.findall(r"^(IPAddress(?:Deny|Allow))=(.*)$", hardening, re.M))
    assert set(ip_lists.get("IPAddressDeny", "").split()) == {"0.0.0.0/0", "::/0"}, output
    assert set(ip_lists.get("IPAddressAllow", "").split()) == {"127.0.0.0/8", "::1/128"}, output
    assert "probe: open an AF_PACKET socket: refused (EAFNOSUPPORT)" in hardening, output  # RestrictAddressFamilies=

    assert re.search(r"stop exit: 0 success 0", section(output, "stop")), output
    journal = section(output, "journal")
    assert "Watchdog timeout" in journal, output
    assert re.search(r"IDLE, not starting by itself: the last run \(pid \d+, started [^)]+\) did not end", journal), output
    assert re.search(r"^loop: \d+ cycles, \d+ overruns", journal, re.M), output  # the runs' summaries
    assert "ufmd: stopped, output safe (0 V, confirmed by the sim device)" in journal, output
