"""Carried state is visible and revocable: accepted gains are kept with who set them and when,
the next start says so, `ufmd gains reset` returns to the configured gains through the checks
and the audit log of any set (now, and at the next start), and the daemon logs refusals."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from daemon_process import REPO, running_daemon, wait_for
from ufmd.messages import MessageError, gains_map, parse_gains_reset
from ufmd.pid import PAPER_FPA_GAINS, GainBounds, PidGains


def ufmd_client(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ufmd", *args], capture_output=True, text=True, timeout=60, cwd=REPO)


def test_gains_reset_returns_to_the_configured_gains_now_and_at_the_next_start(tmp_path):
    state = tmp_path / "state"
    gains_file = state / "gains.json"
    with running_daemon(tmp_path) as first, first.client() as client:
        assert client.set_gains(PidGains(5.0, 4.0, 0.6), requester="alice")["ok"]
        assert not client.set_gains(PidGains(50.0, 4.0, 0.4), requester="bob")["ok"]
        wait_for(gains_file.exists, 5.0, "gains.json written")
    assert "gains/set from bob rejected: kp = 50.0 outside the allowed [2, 7]" in first.output()

    with running_daemon(tmp_path) as second, second.client() as client:
        assert "ufmd: gains Kp=5 Ki=4 Kd=0.6, persisted: set " in second.output() and " by alice" in second.output()
        got = client.gains()
        assert got["origin"].startswith("persisted: set ") and got["configured"] == gains_map(PAPER_FPA_GAINS)
        shown = ufmd_client("gains", "get", "--connect", second.endpoint)
        assert shown.returncode == 0 and "ufmd gains reset returns to them" in shown.stdout, shown
        reset = ufmd_client("gains", "reset", "--connect", second.endpoint)
        assert reset.returncode == 0, reset.stderr
        assert reset.stdout.startswith("reset to the configured gains: Kp=6 Ki=4.4613 Kd=0.5 from cycle ")
        assert f"({gains_file} removed)" in reset.stdout
        wait_for(lambda: not gains_file.exists(), 5.0, "gains.json removed")
        status = client.status()
        assert status["gains"] == gains_map(PAPER_FPA_GAINS) and "reset to the configured gains" in status["gains_origin"]
        lines = ufmd_client("status", "--connect", second.endpoint).stdout.splitlines()
        assert len(lines) >= 6 and all(len(line) <= 80 for line in lines), lines

    with running_daemon(tmp_path) as third:
        assert "ufmd: gains Kp=6 Ki=4.4613 Kd=0.5, configured (built-in defaults)" in third.output()
    audit = [json.loads(line) for line in (state / "audit.jsonl").read_text().splitlines()]
    resets = [record for record in audit if record["key"].endswith("/gains/reset")]
    assert len(resets) == 1 and resets[0]["result"] == "accepted" and resets[0]["new"] == gains_map(PAPER_FPA_GAINS)
    assert resets[0]["old"] == gains_map(PidGains(5.0, 4.0, 0.6))


def test_a_reset_is_judged_as_a_set_request_for_the_configured_gains():
    bounds = GainBounds()
    request = parse_gains_reset({"v": 1, "requester": "carol"}, PAPER_FPA_GAINS, bounds)
    assert request.gains == PAPER_FPA_GAINS and request.reset and request.requester == "carol"
    assert parse_gains_reset(None, PAPER_FPA_GAINS, bounds).gains == PAPER_FPA_GAINS
    with pytest.raises(MessageError, match="unknown field"):
        parse_gains_reset({"v": 1, "kp": 5.0}, PAPER_FPA_GAINS, bounds)
    with pytest.raises(MessageError, match=r"kp = 50.0 outside the allowed \[2, 7\]"):
        parse_gains_reset(None, PidGains(50.0, 4.0, 0.4), bounds)
