"""The unit file passes systemd's own checks, and the install script puts every file in its
place under a DESTDIR without touching the system."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
UNIT = REPO / "systemd" / "ufmd.service"
INSTALL = REPO / "systemd" / "install.sh"
EXEC_START = "/opt/ufmd/venv/bin/ufmd"

needs_systemd_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze is missing (Debian: apt-get install systemd)",
)


@needs_systemd_analyze
def test_unit_verifies(tmp_path):
    """verify also checks that ExecStart= is executable: where the venv is not installed (any
    machine but the rig) the check runs on a copy whose ExecStart= names a stub."""
    unit = UNIT
    if not Path(EXEC_START).exists():
        stub = tmp_path / "ufmd"
        stub.write_text("#!/bin/sh\n")
        stub.chmod(0o755)
        unit = tmp_path / "ufmd.service"
        unit.write_text(UNIT.read_text().replace(EXEC_START, str(stub)))
    result = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stderr == "", result.stderr


@needs_systemd_analyze
def test_unit_exposure_is_at_most_2_0():
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(UNIT)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    match = re.search(r"Overall exposure level for ufmd.service: (\d+\.\d)", result.stdout)
    assert match, result.stdout
    assert float(match.group(1)) <= 2.0, result.stdout


def test_unit_grants_real_time_without_imposing_it_on_every_thread():
    settings = [line.split("=", 1)[0] for line in UNIT.read_text().splitlines() if "=" in line and not line.startswith("#")]
    assert {"LimitRTPRIO", "LimitMEMLOCK", "WatchdogSec", "Type", "User", "SupplementaryGroups"} <= set(settings)
    assert "CPUSchedulingPolicy" not in settings and "RestrictRealtime" not in settings


def install(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(INSTALL), *args], capture_output=True, text=True, timeout=60)


def test_install_places_the_files_under_destdir_and_only_prints_the_system_steps(tmp_path):
    result = install("--destdir", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "etc/systemd/system/ufmd.service").read_text() == UNIT.read_text()
    assert (tmp_path / "etc/ufmd/ufmd.toml").read_text() == (REPO / "systemd/ufmd-sim.toml").read_text()
    assert (tmp_path / "etc/sysusers.d/ufmd.conf").exists()
    assert (tmp_path / "etc/tmpfiles.d/ufmd.conf").read_text() == (REPO / "systemd/ufmd.tmpfiles").read_text()
    assert (tmp_path / "etc/udev/rules.d/60-ufmd.rules").exists()
    for step in ("-m venv /opt/ufmd/venv", "pip install", "systemd-sysusers", "systemd-tmpfiles --create",
                 "systemctl enable ufmd.service"):
        assert re.search(rf"^would run: .*{re.escape(step)}", result.stdout, re.M), result.stdout
    assert not (tmp_path / "opt").exists()


def test_install_keeps_an_existing_configuration(tmp_path):
    config = tmp_path / "etc/ufmd/ufmd.toml"
    config.parent.mkdir(parents=True)
    config.write_text("[loop]\nperiod_s = 0.005\n")
    result = install("--destdir", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert config.read_text() == "[loop]\nperiod_s = 0.005\n"
    assert f"keep {config}" in result.stdout


def test_install_dry_run_changes_nothing(tmp_path):
    result = install("--dry-run", "--destdir", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "+ install -D -m 0644" in result.stdout
    assert list(tmp_path.iterdir()) == []


def test_the_daemon_does_not_import_numba():
    """numba's import asks for executable memory, which the unit forbids (MemoryDenyWriteExecute=yes):
    `ufmd run` fails at once if the command line's modules import it (the tuner alone may)."""
    code = "import sys, ufmd.cli, ufmd.daemon; print(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite')))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
