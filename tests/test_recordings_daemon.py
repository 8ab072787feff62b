"""`ufmd cmd record start|stop` over Zenoh against the real daemon on the simulated rig (real
time, a free loopback port): the run's folder, its audit records, and the daemon's end ending a
run it records."""

from __future__ import annotations

import json
import subprocess
import sys

from daemon_process import REPO, running_daemon, wait_for
from ufmd.run_files import find_run, list_runs

DEADLINE_S = 30.0


def _ufmd(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ufmd", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=DEADLINE_S)


def _cycle(daemon) -> int:
    with daemon.client() as client:
        return client.status()["cycle"]


def test_record_start_and_stop_over_zenoh_keep_the_run_with_its_metadata(tmp_path):
    state_dir = tmp_path / "state"
    with running_daemon(tmp_path, state_dir=state_dir) as daemon:
        connect = ["--connect", daemon.endpoint]
        started = _ufmd("cmd", "record", "start", "--label", "over zenoh", *connect, "--json")
        assert started.returncode == 0, started.stderr
        first = json.loads(started.stdout)
        assert first["ok"] and first["run"]["id"]
        again = _ufmd("cmd", "record", "start", *connect)
        assert again.returncode == 1 and "already recording run" in again.stderr
        wait_for(lambda: _cycle(daemon) >= first["cycle"] + 150, DEADLINE_S, "150 cycles recorded")
        stopped = _ufmd("cmd", "record", "stop", *connect, "--json")
        assert stopped.returncode == 0, stopped.stderr
        last = json.loads(stopped.stdout)
        assert last["run"]["id"] == first["run"]["id"] and last["run"]["lost"] == 0
    run = find_run(state_dir, first["run"]["id"])
    assert run.meta["label"] == "over zenoh" and run.meta["samples"] == last["run"]["samples"] >= 150
    assert run.meta["end"].startswith("stopped by request of ")
    assert len(run.columns()["t_s"]) == run.meta["samples"]
    audit = [json.loads(line) for line in (state_dir / "audit.jsonl").read_text().splitlines()]
    records = [r for r in audit if r["key"].endswith("/cmd/record")]
    assert [(r["arguments"]["action"], r["result"]) for r in records] == [
        ("start", "accepted"), ("start", "rejected"), ("stop", "accepted")]
    shown = _ufmd("runs", "show", run.run_id, "--state-dir", str(state_dir))
    assert shown.returncode == 0 and "over zenoh" in shown.stdout


def test_the_daemons_stop_ends_the_run_it_records(tmp_path):
    state_dir = tmp_path / "state"
    with running_daemon(tmp_path, state_dir=state_dir) as daemon:
        started = _ufmd("cmd", "record", "start", "--connect", daemon.endpoint)
        assert started.returncode == 0, started.stderr
        stopped = _ufmd("cmd", "stop", "--connect", daemon.endpoint)
        assert stopped.returncode == 0, stopped.stderr
        daemon.proc.wait(DEADLINE_S)
    (run,) = list_runs(state_dir)
    assert run.complete and run.meta["end"] == "the daemon stopped" and run.meta["lost"] == 0
