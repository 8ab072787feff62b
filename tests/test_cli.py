"""The `ufmd` command end to end, in subprocesses the tests start and always reap."""

from __future__ import annotations

import os
import re
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import ufmd as ufmd_package
from daemon_process import free_port
from ufmd.telemetry_schema import FIELDS

REPO = Path(__file__).resolve().parents[1]


def ufmd(*args: str, timeout_s: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ufmd", *args], capture_output=True, text=True, timeout=timeout_s, cwd=REPO
    )


def max_overshoot(output: str) -> float:
    match = re.search(r"max overshoot ([\d.]+)%", output)
    assert match, output
    return float(match.group(1))


def test_virtual_time_run_prints_the_summary_and_heuristic_gains_overshoot_more():
    fpa = ufmd("run", "--sim", "--duration", "21", "--virtual-time")
    heuristic = ufmd("run", "--sim", "--duration", "21", "--virtual-time", "--kp", "3", "--ki", "3", "--kd", "0.8")
    for result in (fpa, heuristic):
        assert result.returncode == 0, result.stderr
        assert "segment" in result.stdout and "MSE" in result.stdout
        assert "loop: 2100 cycles, 0 overruns" in result.stdout
    assert max_overshoot(heuristic.stdout) > max_overshoot(fpa.stdout)


def test_a_fault_exits_non_zero_with_the_reason(tmp_path):
    cfg = tmp_path / "tight.toml"
    cfg.write_text("[safety]\nhub_angle_max_rad = 0.33\nreference_margin_rad = 0.0\n")  # the first overshoot leaves it
    result = ufmd("run", "--config", str(cfg), "--duration", "5", "--virtual-time")
    assert result.returncode == 1
    assert "FAULT: hub angle" in result.stdout and "outside [-1.5, 0.33] rad" in result.stdout


def test_a_reference_beyond_the_safety_limits_is_refused_at_load(tmp_path):
    cfg = tmp_path / "far.toml"
    cfg.write_text('[reference]\nkind = "step"\namplitude_rad = 5.0\n')
    result = ufmd("check-config", str(cfg))
    assert result.returncode == 2
    assert "[reference] reference step spans [0, 5] rad, outside [-1.3, 1.3] rad" in result.stderr


def test_check_config_accepts_the_example_and_rejects_a_bad_file(tmp_path):
    ok = ufmd("check-config", "systemd/ufmd-sim.toml")
    assert ok.returncode == 0 and "ok" in ok.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text("[gains]\nkp = 'six'\n")
    result = ufmd("check-config", str(bad))
    assert result.returncode == 2
    assert f"{bad}: [gains] kp = 'six': expected a number" in result.stderr


def test_model_shows_coefficients_poles_and_the_warning():
    result = ufmd("model", "paper-fpa2")
    assert result.returncode == 0
    assert "a = [-1.925, 0.9251]" in result.stdout and "pole magnitudes 0.9986, 0.9264" in result.stdout
    assert "printed digits are not enough" in result.stderr


def read_until(proc: subprocess.Popen, pattern: str, deadline_s: float) -> str:
    """Read proc's stdout until a line matches `pattern` or the deadline passes."""
    seen = ""
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + deadline_s
    try:
        while time.monotonic() < end:
            if not sel.select(timeout=max(0.0, end - time.monotonic())):
                continue
            line = proc.stdout.readline()
            if not line:
                break
            seen += line
            if re.search(pattern, line):
                return seen
    finally:
        sel.close()
    raise AssertionError(f"no line matching {pattern!r} within {deadline_s} s; got:\n{seen}")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_real_time_run_prints_status_and_stops_safe_on_a_signal(sig, tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "ufmd", "run", "--sim", "--autostart", "--state-dir", str(tmp_path),
         "--listen", f"tcp/127.0.0.1:{free_port()}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        seen = read_until(proc, r"RUNNING .*wake p99=.*overruns=", deadline_s=30)
        seen += read_until(proc, r"RUNNING", deadline_s=10)  # a second status line
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "loop:" in out and "FAULT" not in out
    assert "ufmd: stopped, output safe (0 V, confirmed by the sim device)" in out
    assert re.search(r"t=\s+\d+\.\d+ s RUNNING\s+r=[+-]\d\.\d{3} y=[+-]\d\.\d{4} rad u=\s*[+-]\d+\.\d{3} V", seen)


def test_a_recorded_run_can_be_identified(tmp_path):
    record = tmp_path / "run.csv"
    run = ufmd("run", "--sim", "--duration", "21", "--virtual-time", "--record", str(record))
    assert run.returncode == 0 and "2100 samples recorded" in run.stdout
    header = record.read_text().splitlines()[0]
    assert header == ",".join(f.name for f in FIELDS)
    ident = ufmd("identify", str(record), "--input", "u_volts", "--output", "y_rad", "--orders", "2",
                 "--methods", "ls", "--no-progress")
    assert ident.returncode == 0, ident.stderr
    assert "Ts = 0.01 s" in ident.stdout and "best ls: ARX(2)" in ident.stdout


def test_a_run_on_a_reference_without_segments_ends_with_its_summary(tmp_path):
    cfg = tmp_path / "sine.toml"
    cfg.write_text('[reference]\nkind = "sine"\namplitude_rad = 0.3\nfrequency_hz = 0.2\n')
    result = ufmd("run", "--config", str(cfg), "--duration", "5", "--virtual-time")
    assert result.returncode == 0, result.stderr
    assert "MSE" in result.stdout and "loop: 500 cycles" in result.stdout


SUB_COMMANDS = ["run", "check-config", "model", "completion", "gains", "status", "cmd", "watch", "identify", "tune",
                "runs", "report", "sim-device"]


@pytest.mark.parametrize("command", SUB_COMMANDS)
def test_every_sub_command_has_a_working_help_and_version(command):
    result = ufmd(command, "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: ufmd {command}")
    version = ufmd(command, "--version")
    assert version.returncode == 0 and version.stdout == f"ufmd {ufmd_package.__version__}\n", version


def test_the_help_opens_with_what_ufmd_does_and_the_cmd_help_lists_the_reference_kinds():
    top = ufmd("--help").stdout
    assert top.splitlines()[2].startswith("ufmd runs the PID control loop of the underwater flexible manipulator")
    assert "ufmd cmd stop" in top and "130 interrupted" in top
    cmd = ufmd("cmd", "--help").stdout
    assert "{bang-bang,step,square,sine,hold,none,prbs,multisine,chirp,steps}" in cmd and "stop       the output safe, then the daemon ends" in cmd


def complete(line: str, tmp_path: Path) -> list[str]:
    """What bash's tab completion offers for `line` (argcomplete's protocol, answered into a file)."""
    answer = tmp_path / "completions"
    env = {**os.environ, "_ARGCOMPLETE": "1", "_ARGCOMPLETE_SHELL": "bash", "COMP_LINE": line,
           "COMP_POINT": str(len(line)), "_ARGCOMPLETE_STDOUT_FILENAME": str(answer)}
    result = subprocess.run([sys.executable, "-m", "ufmd"], capture_output=True, text=True, timeout=60, cwd=REPO,
                            env=env)
    assert result.returncode == 0, result.stderr
    return [word.strip() for word in answer.read_text().split("\v")]


def test_tab_completion_offers_the_commands_and_a_sub_command_s_options(tmp_path):
    assert "gains" in complete("ufmd ga", tmp_path)
    assert {"get", "set", "reset"} <= set(complete("ufmd gains ", tmp_path))
    assert {"--kp", "--ki", "--kd"} <= set(complete("ufmd gains set --k", tmp_path))
    assert {"step", "sine"} <= set(complete("ufmd cmd reference --kind ", tmp_path))
    bash = ufmd("completion", "bash")
    assert bash.returncode == 0 and "complete " in bash.stdout and "ufmd" in bash.stdout
