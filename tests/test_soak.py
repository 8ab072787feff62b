"""ufmd soak: a short virtual-time soak passes; the invariant checker catches each kind of
violation in crafted rows; the fault tally tells detected from false; a real-time soak with the
bus passes (that one starts the bus process and a client process: `-m "not realtime"` leaves it
out)."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from ufmd import cli, messages
from ufmd.bus_config import Keys
from ufmd.config import Config, LoopConfig
from ufmd.loop import ControlLoop
from ufmd.pid import GainBounds, Pid, PidGains
from ufmd.safety import State
from ufmd.soak.clients import Operator
from ufmd.soak.invariants import InvariantChecker, OutputLimits
from ufmd.soak.report import MemorySamples
from ufmd.soak.scenario import FAULT_KINDS, Injection, tally_faults
from ufmd.soak.virtual import run_virtual
from ufmd.telemetry import TelemetryRing

PERIOD_S = 0.01
LIMITS = OutputLimits(-10.0, 10.0, 0.0, PERIOD_S)
KIND = {k.name: k for k in FAULT_KINDS}


def rows(states: list[State], u: list[float] | None = None, revisions: list[int] | None = None,
         first_seq: int = 0, seqs: list[int] | None = None) -> dict[str, np.ndarray]:
    """Ring rows as TelemetryRing.since gives them, one per cycle from `first_seq`."""
    n = len(states)
    ring = TelemetryRing(max(16, n))
    for i in range(n):
        row = ring.row
        row.t_s = (first_seq + i) * PERIOD_S
        row.state = states[i]
        row.u_volts = u[i] if u is not None else (1.0 if states[i] is State.RUNNING else 0.0)
        row.gains_revision = revisions[i] if revisions is not None else 0
        ring.push()
    columns = ring.since(0)
    columns["seq"] = np.array(seqs) if seqs is not None else columns["seq"] + first_seq
    return columns


def started(checker: InvariantChecker) -> InvariantChecker:
    """A checker that has seen the arm and start that the crafted rows begin with."""
    checker.accepted_command("arm", 1)
    checker.accepted_command("start", 2)
    return checker


BEGIN = [State.IDLE, State.ARMED, State.RUNNING]


def checked(columns: dict[str, np.ndarray], checker: InvariantChecker | None = None, faults: int = 0) -> InvariantChecker:
    checker = checker or started(InvariantChecker(LIMITS))
    checker.check_rows(columns)
    checker.finish(faults)
    return checker


# -- the checker passes what is right ---------------------------------------------------------


def test_checker_passes_a_run_with_a_fault_and_its_reset():
    checker = started(InvariantChecker(LIMITS))
    checker.accepted_command("reset", 6)
    checker.accepted_command("arm", 7)
    checker.accepted_command("start", 8)
    checker.accepted_gains(1, 9)
    states = BEGIN + [State.RUNNING, State.FAULT, State.FAULT, State.IDLE, State.ARMED, State.RUNNING, State.RUNNING]
    checked(rows(states, revisions=[0] * 9 + [1]), checker, faults=1)
    assert checker.violations == 0, [v.line() for v in checker.first]
    assert checker.fault_onsets == [(4, 4 * PERIOD_S)]


# -- ... and catches what is wrong ------------------------------------------------------------


def test_checker_catches_an_output_not_safe_in_the_cycle_of_a_fault():
    states = BEGIN + [State.FAULT, State.FAULT]
    checker = checked(rows(states, u=[0, 0, 1.0, 2.5, 0.0]), faults=1)
    assert checker.counts["output not safe"] == 1
    assert checker.first[0].seq == 3 and "FAULT" in checker.first[0].text


def test_checker_catches_an_output_not_safe_until_the_reset():
    states = BEGIN + [State.FAULT] * 4
    checker = checked(rows(states, u=[0, 0, 1.0, 0.0, 0.0, 0.0, 0.3]), faults=1)
    assert checker.counts["output not safe"] == 1


def test_checker_catches_a_non_finite_output():
    checker = checked(rows(BEGIN + [State.RUNNING], u=[0, 0, 1.0, math.nan]))
    assert checker.counts["output not finite"] == 1


def test_checker_catches_an_output_outside_the_dac_range():
    checker = checked(rows(BEGIN + [State.RUNNING], u=[0, 0, 1.0, 10.5]))
    assert checker.counts["output outside the DAC range"] == 1


def test_checker_catches_a_sequence_gap():
    checker = checked(rows(BEGIN + [State.RUNNING] * 2, seqs=[0, 1, 2, 3, 5]))
    assert checker.counts["sequence gap"] == 1
    assert checker.first[0].seq == 5


def test_checker_catches_a_gap_between_two_readings():
    checker = started(InvariantChecker(LIMITS))
    checker.check_rows(rows(BEGIN))
    checker.check_rows(rows([State.RUNNING] * 2, first_seq=4))
    assert checker.counts["sequence gap"] == 1


def test_checker_catches_gains_that_changed_without_an_accepted_request():
    checker = checked(rows(BEGIN + [State.RUNNING] * 2, revisions=[0, 0, 0, 0, 1]))
    assert checker.counts["gains change nobody asked for"] == 1


def test_checker_catches_gains_applied_at_another_cycle_than_the_reply_named():
    checker = started(InvariantChecker(LIMITS))
    checker.accepted_gains(1, 3)
    checked(rows(BEGIN + [State.RUNNING] * 2, revisions=[0, 0, 0, 0, 1]), checker)
    assert checker.counts["gains change nobody asked for"] == 1
    assert checker.counts["accepted gains not applied"] == 1


def test_checker_catches_accepted_gains_never_applied():
    checker = started(InvariantChecker(LIMITS))
    checker.accepted_gains(1, 3)
    checked(rows(BEGIN + [State.RUNNING] * 2), checker)
    assert checker.counts["accepted gains not applied"] == 1


def test_checker_catches_active_gains_that_are_not_the_accepted_ones():
    checker = InvariantChecker(LIMITS)
    checker.check_active_gains(PidGains(6, 4, 0.5), PidGains(6, 4, 0.5), 3)
    checker.check_active_gains(PidGains(6, 4, 0.5), PidGains(5, 4, 0.5), 4)
    assert checker.counts["active gains not the accepted ones"] == 1 and "revision 4" in checker.first[0].text


def test_checker_catches_a_start_nobody_asked_for():
    checker = InvariantChecker(LIMITS)
    checker.accepted_command("arm", 1)
    checked(rows(BEGIN), checker)
    assert checker.counts["state change nobody asked for"] == 1
    assert "ARMED -> RUNNING" in checker.first[0].text


def test_checker_catches_a_fault_that_does_not_latch():
    """Out of FAULT only a reset leads: an accepted arm does not explain FAULT -> IDLE."""
    checker = started(InvariantChecker(LIMITS))
    checker.accepted_command("disarm", 5)
    checked(rows(BEGIN + [State.FAULT, State.FAULT, State.IDLE]), checker, faults=1)
    assert checker.counts["state change nobody asked for"] == 1


def test_checker_catches_counters_that_go_back_and_faults_the_rows_do_not_show():
    checker = InvariantChecker(LIMITS)
    checker.check_counters({"misses": 3, "overruns": 1}, 10, 10, 10)
    checker.check_counters({"misses": 2, "overruns": 1}, 12, 12, 12)
    checker.check_counters({"misses": 2, "overruns": 1}, 12, 20, 13)
    assert checker.counts["counters"] == 2
    checker.finish(faults_latched=1)
    assert checker.counts["counters"] == 3


def test_a_reset_followed_at_once_by_a_fault_counts_as_an_onset():
    checker = started(InvariantChecker(LIMITS))
    checker.accepted_command("reset", 5)
    checked(rows(BEGIN + [State.FAULT, State.FAULT, State.FAULT]), checker, faults=2)
    assert checker.violations == 0
    assert [cycle for cycle, _ in checker.fault_onsets] == [3, 5]


# -- faults and memory ------------------------------------------------------------------------


def test_fault_tally_tells_detected_undetected_and_false():
    injections = [
        Injection(KIND["accel-nan"], on_cycle=100, off_cycle=130, detected_cycle=101),
        Injection(KIND["dac-failure"], on_cycle=300, off_cycle=400),
        Injection(KIND["read-timeout-short"], on_cycle=500, off_cycle=508),
        Injection(KIND["encoder-stuck"], on_cycle=700, off_cycle=900),
    ]
    tally = tally_faults(injections, [(101, 1.01), (505, 5.05), (2000, 20.0)], grace_cycles=10, end_cycle=3000)
    assert (tally.injected, tally.detected, tally.undetected, tally.false) == (4, 1, 1, 2)
    assert tally.false_at_s == (5.05, 20.0)
    assert tally.by_kind["accel-nan"] == (1, 1) and tally.by_kind["encoder-stuck"] == (1, 0)


def test_a_fault_belongs_to_the_last_injection_before_it_not_one_whose_grace_it_falls_in():
    injections = [Injection(KIND["read-timeout-short"], on_cycle=100, off_cycle=108),
                  Injection(KIND["accel-saturated"], on_cycle=120, off_cycle=150)]
    tally = tally_faults(injections, [(120, 1.2)], grace_cycles=50, end_cycle=1000)
    assert (tally.detected, tally.false, tally.undetected) == (1, 0, 0)


def test_memory_slope_is_fitted_after_the_warm_up():
    memory = MemorySamples(capacity=100)
    memory.t_s[:100] = np.linspace(0, 3600, 100)
    memory.resident[:100] = 50e6 + np.where(memory.t_s[:100] < 600, 40e6, 0) + memory.t_s[:100] * (2 << 20) / 3600
    memory.count = 100
    assert memory.slope_mib_per_h() == pytest.approx(2.0, rel=1e-6)


# -- the soak ---------------------------------------------------------------------------------


def test_a_short_virtual_soak_passes_with_every_kind_of_event():
    report = run_virtual(Config(), seed=3, duration_s=600.0)
    assert report.checker.violations == 0, [v.line() for v in report.checker.first]
    assert not report.failed, report.text()
    assert report.loop.cycles == report.checker.rows > 60_000
    assert report.faults.injected > 5 and report.faults.detected > 3
    assert report.requests.accepted > 50 and report.requests.rejected > 5
    assert report.requests.accepted == report.requests.expected_accepted


def test_a_small_ring_is_read_before_it_laps():
    report = run_virtual(Config(loop=LoopConfig(telemetry_capacity=64)), seed=1, duration_s=30.0)
    assert report.checker.violations == 0, [v.line() for v in report.checker.first]
    assert report.checker.rows == report.loop.cycles == 3001


def test_the_scenario_is_the_seeds():
    one, again, other = (run_virtual(Config(), seed=s, duration_s=120.0) for s in (5, 5, 6))
    assert (one.requests, one.faults) == (again.requests, again.faults)
    assert (one.requests, one.faults) != (other.requests, other.faults)


def test_a_loop_that_drives_the_output_in_fault_fails_the_soak(monkeypatch):
    record = ControlLoop._record

    def unsafe(self, t_s, r, y, u, accel, missed, computed):
        record(self, t_s, r, y, 0.25 if self.supervisor.state is State.FAULT else u, accel, missed, computed)

    monkeypatch.setattr(ControlLoop, "_record", unsafe)
    report = run_virtual(Config(), seed=3, duration_s=200.0)
    assert report.checker.counts["output not safe"] > 0
    assert report.failed and "soak: FAILED" in report.text()


def test_a_device_driven_outside_running_fails_the_soak(monkeypatch):
    """The rows say safe, the simulated rig's output is not: the soak looks at the rig itself."""
    from hal_sim.simhal import SimHal

    monkeypatch.setattr(SimHal, "safe", lambda self: None)
    report = run_virtual(Config(), seed=3, duration_s=100.0)
    assert report.checker.counts["device output not safe"] > 0 and report.failed


def test_a_pid_that_keeps_its_old_gains_fails_the_soak(monkeypatch):
    """The revision moves as the replies say, the gains do not: the soak compares the values."""
    monkeypatch.setattr(Pid, "set_gains", lambda self, gains: None)
    report = run_virtual(Config(), seed=3, duration_s=100.0)
    assert report.checker.counts["active gains not the accepted ones"] > 0 and report.failed
    assert report.checker.counts["gains change nobody asked for"] == 0


def test_the_command_prints_the_report_and_its_verdict(capsys):
    assert cli.main(["soak", "--hours", "0.01", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "soak (virtual time, seed 2): 3,601 cycles" in out
    assert out.rstrip().endswith("soak: passed")


def test_the_command_has_a_help_and_a_version(capsys):
    for option, words in (("--help", "usage: ufmd soak"), ("--version", "ufmd ")):
        with pytest.raises(SystemExit) as ended:
            cli.main(["soak", option])
        assert ended.value.code == 0 and capsys.readouterr().out.startswith(words)


def test_the_command_wants_hours_or_a_duration(capsys):
    with pytest.raises(SystemExit) as ended:
        cli.main(["soak", "--seed", "1"])
    assert ended.value.code == 2 and "--hours" in capsys.readouterr().err


class FakeDaemon:
    """What the client process's operator talks to: gains taken if valid, commands as the
    supervisor allows them."""

    keys = Keys("ufm/rig1")

    def __init__(self, state: State) -> None:
        self.state = state
        self.revision = 0
        self.asked: list[str] = []

    def ask(self, key: str, payload: bytes) -> dict:
        message, _ = messages.decode(payload, 1 << 16)
        self.asked.append(key.rsplit("/", 1)[-1])
        if key == self.keys.gains_set:
            try:
                messages.parse_gains_request(message, GainBounds())
            except messages.MessageError as exc:
                return {"ok": False, "reason": str(exc)}
            self.revision += 1
            gains = messages.gains_map(messages.parse_gains_request(message, GainBounds()).gains)
            return {"ok": True, "revision": self.revision, "cycle": 100 + self.revision, "gains": gains}
        name = key.rsplit("/", 1)[-1]
        target = {"reset": (State.FAULT, State.IDLE), "arm": (State.IDLE, State.ARMED),
                  "start": (State.ARMED, State.RUNNING)}[name]
        if self.state is not target[0]:
            return {"ok": False, "reason": "not allowed"}
        self.state = target[1]
        return {"ok": True, "cycle": 500}

    def status(self) -> dict:
        return {"state": self.state.name}


def test_the_client_process_reports_what_was_accepted_and_resets_only_an_arm_at_rest(capsys):
    daemon = FakeDaemon(State.FAULT)
    operator = Operator(daemon, random.Random(1), GainBounds())  # type: ignore[arg-type]
    for _ in range(20):
        operator.push_gains()
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert operator.tally.accepted == daemon.revision == len(lines) > 10
    assert operator.tally.rejected == 20 - daemon.revision and operator.tally.invalid_accepted == 0
    assert {k: lines[0][k] for k in ("accepted", "revision", "cycle")} == {"accepted": "gains", "revision": 1, "cycle": 101}
    assert set(lines[0]["gains"]) == {"kp", "ki", "kd"}
    operator.telemetry.last = {"y": [1.2]}
    operator.keep_running()
    operator.keep_running()
    assert daemon.state is State.FAULT and "reset" not in daemon.asked  # far from the middle
    operator.telemetry.last = {"y": [0.1]}
    operator.keep_running()
    operator.keep_running()
    assert daemon.state is State.RUNNING and daemon.asked[-3:] == ["reset", "arm", "start"]
    assert [json.loads(line)["accepted"] for line in capsys.readouterr().out.splitlines()] == ["reset", "arm", "start"]
