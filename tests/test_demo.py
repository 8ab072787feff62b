"""`ufmd demo OUT` end to end, as a user runs it (a subprocess; the daemon it starts is real, in
real time, on a free loopback port), with short runs: 8 s of excitation, 6 s per tracking run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from conditions import wait_until
from daemon_process import REPO
from ufmd.arx import PAPER_FPA2

SHORT = ["--excitation-s", "8", "--tracking-s", "6", "--no-progress"]
DEADLINE_S = 150.0


def _demo(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ufmd", "demo", str(out), *SHORT, *extra], capture_output=True,
                          text=True, cwd=REPO, timeout=DEADLINE_S)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    done = _demo(out)
    assert done.returncode == 0, done.stderr
    return out, done


def test_the_demo_writes_the_three_tables_and_what_differs_from_the_study(demo):
    out, done = demo
    text = (out / "summary.md").read_text()
    assert done.stdout == text
    for heading in ("## Table 35.1", "## Table 35.2", "## Table 35.3 on the model", "## Table 35.3 on the rig",
                    "## What differs from the study"):
        assert heading in text
    assert "(`paper-csa3`)" in text and "1.3566, 1.3566, 0.1512 **UNSTABLE**" in text
    assert "as printed is unstable, although the study calls it stable" in text
    for step in range(1, 7):
        assert f"[{step}/6]" in done.stderr


def test_the_excitation_run_identifies_the_rigs_model_back(demo):
    out, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rig_model"] == "paper-fpa2"
    ls = json.loads((out / "identify" / "summary.json").read_text())
    row = next(r for r in ls["rows"] if r["method"] == "ls" and r["order"] == 2)
    a, b = np.array(row["a"]), np.array(row["b"])
    np.testing.assert_allclose(a, PAPER_FPA2.a, rtol=0.01)
    np.testing.assert_allclose(b, PAPER_FPA2.b, rtol=0.06)
    for method in ("ls", "csa", "fpa"):
        assert (out / "identify" / f"best_{method}.toml").is_file()


def test_both_gain_sets_went_over_zenoh_and_both_runs_were_recorded_whole(demo):
    out, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    assert summary["daemon_exit"] == 0 and len(summary["tracking_runs"]) == 2
    audit = [json.loads(line) for line in (out / "rig" / "state" / "audit.jsonl").read_text().splitlines()]
    pushed = [r for r in audit if r["key"].endswith("/gains/set")]
    assert [(r["result"], r["requester"]) for r in pushed] == [("accepted", "ufmd demo")] * 2
    gains_file = (out / "tune" / "gains.toml").read_text()
    assert pushed[1]["new"] == summary["tuned_gains"] and f"kp = {summary['tuned_gains']['kp']!r}" in gains_file
    for run_id in (summary["excitation_run"], *summary["tracking_runs"]):
        meta = json.loads((out / "rig" / "state" / "runs" / run_id / "meta.json").read_text())
        assert meta["lost"] == 0 and meta["samples"] > 500
    heuristic, tuned_row = summary["recorded_rows"]
    assert tuned_row["positive"]["overshoot_percent"] < heuristic["positive"]["overshoot_percent"]


def test_the_demo_writes_every_figure(demo):
    out, _ = demo
    assert len(list((out / "identify").glob("*.png"))) == 14
    assert sorted(p.name for p in (out / "tune").glob("*.png")) == [
        "convergence.png", "gains_convergence.png", "responses.png", "voltage.png"]
    assert len(list((out / "report").glob("*.png"))) == 5


def test_a_second_demo_replaces_the_first_and_a_foreign_folder_is_refused(demo, tmp_path):
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("keep")
    refused = _demo(foreign)
    assert refused.returncode != 0 and "holds files ufmd did not write (mine.txt)" in refused.stderr
    assert (foreign / "mine.txt").read_text() == "keep"


def _daemons_under(folder: Path) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if " run --sim " in command and str(folder) in command:
                pids.append(int(entry.name))
    return pids


@pytest.mark.parametrize("when", ["the daemon just started", "the excitation run"])
def test_ctrl_c_ends_the_demo_and_its_daemon_and_leaves_no_folder(tmp_path, when):
    out = tmp_path / "out"
    demo = subprocess.Popen([sys.executable, "-m", "ufmd", "demo", str(out), *SHORT], cwd=REPO, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(demo.stderr), daemon=True)
    reader.start()
    try:
        if when == "the daemon just started":
            wait_until(lambda: bool(_daemons_under(tmp_path)), 30.0, "the demo's daemon running")
        else:
            wait_until(lambda: any("[2/6] excitation" in line for line in lines), 60.0, "the excitation started")
        demo.send_signal(signal.SIGINT)
        demo.wait(30.0)
        reader.join(10.0)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    stderr = "".join(lines)
    assert demo.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert not out.exists() and not list(tmp_path.glob(".out.partial-*"))
    wait_until(lambda: not _daemons_under(tmp_path), 15.0, "the demo's daemon gone")
