"""Recorded runs (ufmd.recordings): every cycle kept and the lost ones counted, the run's files
whole or marked incomplete, `cmd record` through the control thread to the main thread, and
`ufmd runs` (list, show, export) with files `ufmd identify` reads. In process, virtual time."""

from __future__ import annotations

import errno
import json

import numpy as np
import pytest

from recording_desk import Desk, recorded_run
from rig import run_cycles, sim_system
from ufmd import messages
from ufmd.bus_link import BusLink
from ufmd.cli import main
from ufmd.ident.data import load
from ufmd.inbox import SetExperiment
from ufmd.link import Link
from ufmd.run_files import DATA_FILE, META_FILE, PARTIAL_SUFFIX, RUNS_DIR, RunError, find_run, list_runs
from ufmd.recordings import fault_count
from ufmd.reference import ExperimentConfig
from ufmd.store import Recorder
from ufmd.telemetry import TelemetryRing
from ufmd.telemetry_schema import FIELDS

def _push(ring: TelemetryRing, count: int) -> None:
    for _ in range(count):
        ring.row.t_s = float(ring.seq)
        ring.push()


def test_a_drain_too_late_counts_every_cycle_the_ring_overwrote(tmp_path):
    ring = TelemetryRing(16)
    recorder = Recorder(tmp_path / "data", ring)
    _push(ring, 100)  # 100 cycles into a ring of 16 before the first drain
    recorder.drain()
    assert recorder.lost == 85  # the 15 newest are kept (the oldest one left may be written over as it is read)
    _push(ring, 10)
    recorder.drain()  # in time: nothing more lost
    rows = recorder.rows()
    assert recorder.lost == 85 and len(rows) == 25
    assert list(rows["t_s"]) == [float(s) for s in range(85, 110)]


def test_a_drain_in_time_loses_nothing_and_a_stop_keeps_only_the_cycles_before_it(tmp_path):
    ring = TelemetryRing(16)
    _push(ring, 5)
    recorder = Recorder(tmp_path / "data", ring, first_seq=3)  # started two cycles ago: still in the ring
    for _ in range(10):
        _push(ring, 8)
        recorder.drain()
    rows = recorder.rows(until_seq=50)
    assert recorder.lost == 0
    assert list(rows["t_s"]) == [float(s) for s in range(3, 50)]


def test_a_stop_after_the_ring_lapped_counts_the_lost_cycles_up_to_the_stop(tmp_path):
    ring = TelemetryRing(16)
    recorder = Recorder(tmp_path / "data", ring)
    _push(ring, 60)
    rows = recorder.rows(until_seq=30)  # every cycle before the stop already overwritten
    assert len(rows) == 0 and recorder.lost == 30


@pytest.fixture
def desk(tmp_path):
    desk = Desk(tmp_path)
    yield desk
    desk.close()


def test_record_start_and_stop_keep_exactly_the_cycles_between_them_with_the_metadata(desk):
    run_cycles(desk.loop, 5)
    started = desk.record("start", label="first try")
    assert started["ok"], started
    first = started["cycle"]
    desk.loop.arm_and_start()
    run_cycles(desk.loop, 300)
    desk.recordings.drain()
    run_cycles(desk.loop, 200)
    stopped = desk.record("stop")
    assert stopped["ok"], stopped
    run = find_run(desk.state_dir, stopped["run"]["id"])
    columns = run.columns()
    assert run.complete and run.meta["samples"] == len(columns["t_s"]) == stopped["run"]["samples"]
    assert run.meta["lost"] == 0
    period = desk.loop.period_s
    assert columns["t_s"][0] == pytest.approx(first * period)  # from the cycle the loop took the start at
    assert columns["t_s"][-1] == pytest.approx((stopped["cycle"] - 1) * period)  # to the one before the stop
    assert np.allclose(np.diff(columns["t_s"]), period)
    meta = run.meta
    assert meta["label"] == "first try" and meta["requester"] == "tester"
    assert meta["ts_s"] == period and meta["input"] == "u_volts" and meta["output"] == "y_rad"
    assert meta["gains"] == {"kp": 6.0, "ki": 4.4613, "kd": 0.5} and meta["model"] == "paper-fpa2"
    assert meta["reference"] == "bang-bang" and len(meta["config_sha256"]) == 64 and meta["ufmd_version"]
    assert meta["experiment"] == ""
    assert meta["end"] == "stopped by request of tester" and meta["faults"] == 0
    assert meta["at_end"] == {"state": "RUNNING"}  # what changed while it recorded
    assert (meta["t_first_s"], meta["t_last_s"]) == (columns["t_s"][0], columns["t_s"][-1])
    assert {c["name"]: c["unit"] for c in meta["columns"]} == {f.name: f.unit for f in FIELDS}


def test_a_second_start_and_a_stop_without_a_run_are_refused_with_the_reason(desk):
    assert not desk.record("stop")["ok"]
    assert "not recording" in desk.record("stop")["detail"]
    assert desk.record("start")["ok"]
    again = desk.record("start")
    assert not again["ok"] and "already recording run" in again["detail"]


def test_the_daemons_end_ends_the_run_with_how_the_daemon_ended(desk):
    assert desk.record("start")["ok"]
    run_cycles(desk.loop, 50)
    desk.recordings.close("the daemon stopped in FAULT: encoder jump")
    (run,) = list_runs(desk.state_dir)
    assert run.complete and run.meta["end"] == "the daemon stopped in FAULT: encoder jump"
    assert run.meta["samples"] == 51  # the 50 cycles and the one that took the request


def test_a_run_never_finished_is_partial_says_so_and_is_never_taken_for_a_run(desk):
    assert desk.record("start")["ok"]
    run_cycles(desk.loop, 50)
    desk.recordings.drain()  # the daemon is killed here: nothing more happens
    (run,) = list_runs(desk.state_dir)
    assert not run.complete and run.path.name.endswith(PARTIAL_SUFFIX)
    assert run.meta["end"] == "recording" and not (run.path / DATA_FILE).exists()
    with pytest.raises(RunError, match="no run"):
        find_run(desk.state_dir, run.run_id)
    with pytest.raises(RunError, match="incomplete run"):
        run.columns()


def test_a_ring_too_small_for_the_drains_counts_the_lost_cycles_in_the_run(tmp_path):
    desk = Desk(tmp_path, capacity=16)
    try:
        assert desk.record("start")["ok"]
        run_cycles(desk.loop, 100)  # no drain for 100 cycles: the ring of 16 laps
        stopped = desk.record("stop")
    finally:
        desk.close()
    meta = find_run(desk.state_dir, stopped["run"]["id"]).meta
    assert meta["lost"] > 0 and meta["samples"] + meta["lost"] == 102
    assert "LOST" in stopped["detail"]


def test_a_record_request_without_recordings_is_refused_with_the_reason(tmp_path):
    system = sim_system()
    ours, theirs = Link.pair()
    link = BusLink(system.loop, 16)
    link.attach(ours)
    system.loop.slack = link.poll
    bus_end = Link(theirs)
    bus_end.send({"kind": "request", "id": 7, **messages.command_request("record", {"action": "start", "label": ""})})
    run_cycles(system.loop, 2)
    reply = bus_end.receive_nowait()
    system.hal.close()
    assert reply["id"] == 7 and not reply["ok"] and "no state directory" in reply["detail"]


@pytest.mark.parametrize("message, reason", [
    (None, "record: expected a payload with at least 'action' (start or stop)"),
    ({"v": 1}, "record: missing field action"),
    ({"v": 1, "action": "pause"}, "record: action = 'pause': expected one of start, stop"),
    ({"v": 1, "action": "start", "label": "x" * 200}, "label: expected a string of at most 128"),
    ({"v": 1, "action": "start", "kind": "step"}, "unknown field(s) kind"),
])
def test_a_malformed_record_request_is_refused_with_its_reason(message, reason):
    with pytest.raises(messages.MessageError) as refused:
        messages.parse_command_request("record", message)
    assert str(refused.value).startswith(reason)


@pytest.fixture
def recorded(tmp_path):
    """A state directory with one run of the bang-bang reference at 100 Hz: 802 cycles (the
    cycle that answers the start, 800, and the one that takes the stop)."""
    return recorded_run(tmp_path, 800)


def test_identify_reads_a_run_folder_and_its_exports_with_their_metadata(recorded, tmp_path, capsys):
    state_dir, run = recorded
    assert main(["runs", "export", run.run_id[:15], "--csv", str(tmp_path / "run.csv"), "--state-dir", str(state_dir)]) == 0
    assert main(["runs", "export", str(run.path), "--mat", str(tmp_path / "run.mat"), "--state-dir", str(state_dir)]) == 0
    u = run.columns()["u_volts"]
    for path in (run.path, run.path / DATA_FILE, tmp_path / "run.csv", tmp_path / "run.mat"):
        record = load(path)  # no --input, --output or --ts: the file says them
        assert (record.input_label, record.output_label) == ("u_volts", "y_rad"), path
        assert (record.input_unit, record.output_unit) == ("V", "rad"), path
        assert record.ts_s == pytest.approx(0.01) and np.allclose(record.u, u), path
        assert record.loop == "closed", path
    text = (tmp_path / "run.csv").read_text()
    assert f"# run = {run.run_id}\n" in text and "# ts_s = 0.01\n" in text
    assert main(["identify", str(run.path), "--methods", "ls", "--orders", "2"]) == 0
    assert "u = u_volts [V], y = y_rad [rad], Ts = 0.01 s" in capsys.readouterr().out


def test_runs_list_and_show_say_what_each_run_was(recorded, tmp_path, capsys):
    state_dir, run = recorded
    (state_dir / RUNS_DIR / ".20260101-000000-abcdef.partial").mkdir()
    (state_dir / RUNS_DIR / ".20260101-000000-abcdef.partial" / META_FILE).write_text(json.dumps(
        {"v": 1, "id": "20260101-000000-abcdef", "started_utc": "2026-01-01 00:00:00 UTC", "end": "recording"}))
    assert main(["runs", "list", "--state-dir", str(state_dir)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("20260101-000000-abcdef") and "INCOMPLETE" in lines[0]
    assert lines[1].startswith(run.run_id) and "802 samples" in lines[1] and "Kp=6" in lines[1]
    assert main(["runs", "show", run.run_id, "--state-dir", str(state_dir)]) == 0
    shown = capsys.readouterr().out
    for text in ("how it ended:   stopped by request of tester", "802 at Ts = 0.01 s (8.02 s), 0 lost",
                 "model:          paper-fpa2", "input u_volts, output y_rad"):
        assert text in shown
    assert main(["runs", "show", "nosuchrun", "--state-dir", str(state_dir)]) == 2
    assert "no run 'nosuchrun'" in capsys.readouterr().err


def test_a_disk_that_fails_mid_run_fails_the_run_with_the_reason_and_the_daemon_goes_on(desk, monkeypatch):
    assert desk.record("start")["ok"]
    run_cycles(desk.loop, 20)

    def full(self, until_seq=None):
        raise OSError(errno.ENOSPC, "No space left on device", str(self.path))

    monkeypatch.setattr(Recorder, "drain", full)
    desk.recordings.drain()
    stopped = desk.record("stop")
    assert not stopped["ok"] and "No space left on device" in stopped["detail"]
    (run,) = list_runs(desk.state_dir)
    assert not run.complete and run.meta["end"].startswith("failed: ") and "No space left" in run.meta["end"]
    monkeypatch.undo()
    assert desk.record("start")["ok"]  # the next run records again


def test_a_runs_folder_that_cannot_be_made_refuses_the_start_with_the_reason(desk):
    desk.state_dir.mkdir(parents=True)
    (desk.state_dir / RUNS_DIR).write_text("not a folder")
    started = desk.record("start")
    assert not started["ok"] and started["detail"].startswith("not recording: ")


def test_the_status_names_the_run_being_recorded(desk):
    assert desk.recordings.status() == ""
    started = desk.record("start")
    assert desk.recordings.status() == f"run {started['run']['id']} from cycle {started['cycle']}"


def test_the_faults_of_a_run_are_counted_as_entries_into_fault():
    assert fault_count(np.array([0, 2, 3, 3, 0, 2, 3])) == 2
    assert fault_count(np.array([3, 3, 0])) == 1 and fault_count(np.array([], dtype=np.int8)) == 0


def test_a_damaged_data_file_is_an_error_that_names_it(recorded):
    _, run = recorded
    run.data_path.write_bytes(run.data_path.read_bytes()[:100])
    with pytest.raises(RunError, match=f"{run.data_path}: unreadable"):
        run.columns()


def test_a_run_recorded_while_an_experiment_plays_names_it(desk):
    experiment = ExperimentConfig(kind="prbs", amplitude_volts=0.5, clock_period_s=0.02, duration_s=2.0)
    desk.loop.inbox.put(SetExperiment(experiment))
    desk.loop.arm_and_start()
    run_cycles(desk.loop, 2)
    assert desk.record("start")["ok"]
    run_cycles(desk.loop, 50)
    stopped = desk.record("stop")
    meta = find_run(desk.state_dir, stopped["run"]["id"]).meta
    assert meta["experiment"] == experiment.describe() and "open loop" in meta["experiment"]
