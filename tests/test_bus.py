"""The Zenoh interface end to end: the daemon on the simulated rig, clients on loopback."""

from __future__ import annotations

import json
import math
import time

import msgpack
import pytest
import zenoh

from daemon_process import running_daemon, wait_for
from rig import HALF_RADIAN_JUMP
from ufmd import messages
from ufmd.pid import PidGains
from ufmd.telemetry_schema import FIELDS, TELEMETRY_VERSION


def next_batch_from(subscriber, client, t_min_s: float, deadline_s: float = 5.0) -> dict:
    def poll():
        sample = subscriber.try_recv()
        if sample is None:
            return None
        batch = client.decode_sample(sample)
        return batch if batch["t"][0] >= t_min_s else None

    return wait_for(poll, deadline_s, f"telemetry from t >= {t_min_s}")


def test_set_gains_then_telemetry_and_status_show_them_and_a_restart_keeps_them(tmp_path):
    new = PidGains(5.0, 4.0, 0.6)
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        subscriber = client.subscribe_telemetry()
        answer = client.set_gains(new, requester="test")
        assert answer["ok"] and answer["gains"] == messages.gains_map(new)
        batch = next_batch_from(subscriber, client, answer["t_s"])
        assert batch["gains"] == messages.gains_map(new)
        assert batch["gains_revision"] == answer["revision"] == 1
        assert batch["telemetry_v"] == TELEMETRY_VERSION
        assert {f.wire: len(batch[f.wire]) for f in FIELDS} == {f.wire: batch["n"] for f in FIELDS}
        assert batch["revision"] == [1] * batch["n"]
        status = client.status()
        assert status["gains"] == messages.gains_map(new) and status["bus"]["gains_accepted"] == 1
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        assert client.gains()["gains"] == messages.gains_map(new)
        assert "gains Kp=5 Ki=4 Kd=0.6, persisted: set " in daemon.output() and " by test" in daemon.output()
    audit = [json.loads(line) for line in (tmp_path / "state" / "audit.jsonl").read_text().splitlines()]
    assert audit[0]["result"] == "accepted" and audit[0]["requester"] == "test"
    assert audit[0]["old"] == messages.gains_map(PidGains(6.0, 4.4613, 0.5))


def raw_request(client, payload: bytes) -> dict:
    return client.ask(client.keys.gains_set, payload)


BAD_REQUESTS = [
    (b"\xc1\x00", "malformed msgpack"),
    (b"{not json", "malformed JSON"),
    (msgpack.packb([1, 2, 3]), "expected a map"),
    (msgpack.packb({"v": 1, "kp": "6", "ki": 1.0, "kd": 0.1}), "kp = '6': expected a number"),
    (msgpack.packb({"v": 1, "kp": True, "ki": 1.0, "kd": 0.1}), "kp = True: expected a number"),
    (msgpack.packb({"v": 1, "kp": math.nan, "ki": 1.0, "kd": 0.1}), "kp = nan: expected a finite number"),
    (b'{"v": 1, "kp": 1.0, "ki": Infinity, "kd": 0.1}', "ki = inf: expected a finite number"),
    (msgpack.packb({"v": 1, "kp": -1.0, "ki": 1.0, "kd": 0.5}), "kp = -1.0 outside the allowed [2, 7]"),
    (msgpack.packb({"v": 1, "kp": 3.0, "ki": 1.0, "kd": 50.0}), "kd = 50.0 outside the allowed [0.5, 3]"),
    (msgpack.packb({"v": 1, "kp": 1.0, "ki": 1.0, "kd": 0.1, "kff": 2.0}), "unknown field(s) kff"),
    (msgpack.packb({"v": 1, "kp": 1.0, "ki": 1.0}), "missing field kd"),
    (msgpack.packb({"kp": 1.0, "ki": 1.0, "kd": 0.1}), "v = None"),
    (msgpack.packb({"v": 1, "kp": 1.0, "ki": 1.0, "kd": 0.1, "requester": "x" * 5000}), "exceeds the limit of 4096"),
    (b'{"v": 1, "kp": 1' + b"0" * 400 + b', "ki": 1.0, "kd": 0.6}', "kp: expected a finite number, got an integer of 401 digits"),
]


def test_every_bad_request_is_answered_with_a_reason_and_changes_nothing(tmp_path):
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        before = client.gains()
        for payload, reason in BAD_REQUESTS:
            answer = raw_request(client, payload)
            assert answer["ok"] is False and reason in answer["reason"], (payload, answer)
        assert client.gains() == before
        status = client.status()
        assert status["state"] == "RUNNING" and status["bus"]["gains_rejected"] == len(BAD_REQUESTS)


def test_a_stock_json_client_can_read_and_set_gains(tmp_path):
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        for reply in client.session.get(client.keys.gains + "?format=json", timeout=3.0):
            assert json.loads(reply.ok.payload.to_bytes())["gains"]["kp"] == 6.0
            break
        else:
            raise AssertionError("no reply")
        request = json.dumps({"v": 1, "kp": 4.0, "ki": 2.0, "kd": 0.6}).encode()
        for reply in client.session.get(client.keys.gains_set, payload=request, timeout=3.0):
            answer = json.loads(reply.ok.payload.to_bytes())
            assert answer["ok"] and answer["gains"] == {"kp": 4.0, "ki": 2.0, "kd": 0.6}
            break
        else:
            raise AssertionError("no reply")


def test_a_flood_of_requests_is_answered_and_the_loop_keeps_its_period(tmp_path):
    def grid_and_missed(client) -> tuple[int, int]:
        status = client.status()
        return status["cycle"], status["loop"]["missed_periods"]

    # The status's cycle is the control process's latest snapshot, sent every status interval:
    # at the default 1 s, two snapshots a 1.1 s flood apart can be 100 cycles apart (found so).
    # At 0.1 s each end is off by at most 10 cycles, which 10 % of the flood's cycles covers.
    config = tmp_path / "ufmd.toml"
    config.write_text("[daemon]\nstatus_interval_s = 0.1\n")
    with running_daemon(tmp_path, "--config", str(config)) as daemon, daemon.client(timeout_s=10.0) as client:
        # A quiet second first: what this machine's own stalls cost the loop, for comparison.
        quiet_start = grid_and_missed(client)
        time.sleep(1.0)
        quiet_end = grid_and_missed(client)
        before = client.status()
        good = messages.encode({"v": 1, "kp": 6.0, "ki": 4.4613, "kd": 0.5}, "msgpack")
        bad = messages.encode({"v": 1, "kp": -6.0, "ki": 4.4613, "kd": 0.5}, "msgpack")
        started = time.monotonic()
        handles = []
        for i in range(1000):  # 1,000 requests in one second, nine bad for each good one
            due = started + i / 1000
            while time.monotonic() < due:
                time.sleep(0.0002)
            handles.append(client.session.get(client.keys.gains_set, payload=good if i % 10 == 0 else bad, timeout=10.0))
        answers = []
        for handle in handles:
            for reply in handle:
                answers.append(messages.decode(reply.ok.payload.to_bytes(), 1 << 20)[0])
                break
        elapsed = time.monotonic() - started
        after = client.status()
    assert len(answers) == 1000
    assert sum(a["ok"] for a in answers) == 100
    assert all("outside the allowed" in a["reason"] for a in answers if not a["ok"])
    assert after["gains"] == before["gains"] and after["state"] == "RUNNING"
    grid = after["cycle"] - before["cycle"]
    assert grid >= 0.9 * elapsed / after["period_s"]  # the grid kept time
    # Periods missed during the flood, per grid cycle, against the quiet second's rate.
    flood_rate = (after["loop"]["missed_periods"] - before["loop"]["missed_periods"]) / grid
    quiet_rate = (quiet_end[1] - quiet_start[1]) / max(1, quiet_end[0] - quiet_start[0])
    assert flood_rate <= quiet_rate + 0.10, (flood_rate, quiet_rate)


def test_commands_change_state_and_refusals_say_why(tmp_path):
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        assert client.command("reset")["ok"] is False
        assert "not allowed in state RUNNING" in client.command("reset")["detail"]
        assert client.command("disarm")["state"] == "IDLE"
        assert client.command("arm")["state"] == "ARMED"
        answer = client.command("reference", {"kind": "step", "amplitude_rad": 0.1})
        assert answer["ok"] and "reference step" in answer["detail"]
        assert client.command("start")["state"] == "RUNNING"
        bad = client.command("reference", {"kind": "zigzag"})
        assert bad["ok"] is False and "kind = 'zigzag'" in bad["reason"]
        wrong = client.ask(client.keys.command("launch"))
        assert wrong["ok"] is False and "unknown command 'launch'" in wrong["reason"]
        assert client.status()["reference"] == "step"
        assert client.command("stop")["state"] == "STOPPED"
        assert wait_for(lambda: daemon.proc.poll() is not None, 10, "exit after stop")
        assert daemon.proc.returncode == 0


def test_a_corrupt_gains_file_is_reported_and_the_configured_gains_are_used(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    (state / "gains.json").write_text('{"v": 1, "kp": 6.0, "ki": ')
    with running_daemon(tmp_path, state_dir=state) as daemon, daemon.client() as client:
        assert client.gains()["gains"] == {"kp": 6.0, "ki": 4.4613, "kd": 0.5}
        log = daemon.output()
    assert "gains.json: unusable, torn or not written by ufmd (JSONDecodeError" in log and "using the configured gains" in log


def test_liveliness_token_tells_the_daemon_is_up(tmp_path):
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        tokens = list(client.session.liveliness().get(client.keys.alive, timeout=3.0))
        assert [str(t.ok.key_expr) for t in tokens] == [client.keys.alive]


def test_watch_shows_live_telemetry_with_rates_and_loss(tmp_path):
    import subprocess
    import sys

    from daemon_process import REPO

    with running_daemon(tmp_path) as daemon:
        result = subprocess.run(
            [sys.executable, "-m", "ufmd", "watch", "--connect", daemon.endpoint, "--duration", "2", "--interval", "0.5"],
            capture_output=True, text=True, timeout=30, cwd=REPO,
        )
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if " lost, " in line]
    assert lines, result.stdout
    assert "RUNNING" in lines[-1] and " 0 lost" in lines[-1] and "Kp=6 Ki=4.4613 Kd=0.5" in lines[-1]


def test_a_fault_is_published_at_once_in_status_and_telemetry_and_reset_works_over_the_bus(tmp_path):
    config = tmp_path / "fault.toml"
    config.write_text('[[sim.faults]]\nkind = "encoder-jump"\nat_s = 8.0\nrad = 0.5\n')
    with running_daemon(tmp_path, "--config", str(config)) as daemon, daemon.client() as client:
        telemetry = client.subscribe_telemetry()
        status = client.session.declare_subscriber(client.keys.status, handler=zenoh.handlers.RingChannel(64))

        def faulted_batch():
            sample = telemetry.try_recv()
            batch = client.decode_sample(sample) if sample is not None else None
            return batch if batch and 3 in batch["state"] else None

        batch = wait_for(faulted_batch, 20.0, "a telemetry batch with the fault")
        first = batch["state"].index(3)
        assert HALF_RADIAN_JUMP.match(batch["fault"]) and batch["u"][first] == 0.0
        assert batch["t"][first] == pytest.approx(8.0, abs=0.011)  # the detecting cycle's own sample

        def fault_status():
            sample = status.try_recv()
            message = client.decode_sample(sample) if sample is not None else None
            return message if message and message["state"] == "FAULT" else None

        assert wait_for(fault_status, 5.0, "a status message saying FAULT")["fault"] == batch["fault"]
        assert client.command("start")["ok"] is False
        assert client.command("reset")["state"] == "IDLE"
        assert client.command("arm")["ok"] and client.command("start")["state"] == "RUNNING"


def test_the_bus_process_dying_never_stops_the_loop_and_it_comes_back(tmp_path):
    import os
    import signal
    from pathlib import Path

    with running_daemon(tmp_path) as daemon:
        with daemon.client() as client:
            assert client.set_gains(PidGains(5.0, 4.0, 0.6))["ok"]
            assert client.status()["gains_origin"].startswith("set ")
        control = daemon.proc.pid
        (bus,) = Path(f"/proc/{control}/task/{control}/children").read_text().split()
        os.kill(int(bus), signal.SIGKILL)

        def answered():
            try:
                with daemon.client(timeout_s=1.0) as client:
                    return client.status()
            except Exception:
                return None

        status = wait_for(lambda: (s := answered()) and s["bus_starts"] == 2 and s, 30.0, "the bus back")
        assert status["state"] == "RUNNING" and status["loop"]["cycles"] > 0
        assert status["gains_origin"].startswith("persisted: set "), status["gains_origin"]  # not start-up's words
        assert daemon.proc.poll() is None
    assert "the bus process exited (status -9); starting it again" in daemon.output()
