"""Identification experiments on the rig: the excitations, the loop playing them open or closed
loop, their refusal before they play, a fault during one, and an open-loop PRBS run on the
simulated rig, recorded and identified back to the rig's own model.

Everything runs in-process in virtual time except the one test that talks to a daemon over
Zenoh (`-k "not zenoh"` leaves it out)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from daemon_process import running_daemon, wait_for
from rig import run_cycles, sim_system
from ufmd import config as config_mod
from ufmd.arx import PAPER_FPA2
from ufmd.checks import SafetyConfig
from ufmd.config import Config, ConfigError
from ufmd.daemon import build_system
from ufmd.excitation import Excitation, ExperimentJudge, angle_violation, predicted_angle_rad
from ufmd.inbox import Reset, SetExperiment
from ufmd.loop import VirtualClock
from ufmd.messages import MessageError, command_request, parse_command_request
from ufmd.parser import parse
from ufmd.reference import NO_DISTURBANCE, ExperimentConfig, chirp, multisine, prbs, steps
from ufmd.safety import State

PERIOD_S = 0.01
#: The simulated rig without the study's disturbance (a load step at 17 s, part of its tracking
#: experiment): an identification run on the rig has none.
NO_DISTURBANCE_TOML = '[sim.disturbance]\nshape = "none"\n'
#: The identification experiment: a PRBS of ±2 V on a 20 ms clock, its levels repeated inverted
#: every 32 clocks so that the near-integrating hub comes back (a plain PRBS of this size drifts
#: out of the angle limits), for 60 s.
IDENTIFICATION = ("--experiment", "prbs", "--amplitude-volts", "2", "--clock-period-s", "0.02",
                  "--inverse-repeat-clocks", "32", "--duration", "60")
#: How close least squares on the recording must come to the rig's model: the encoder's
#: quantisation (8192 counts/rev) is output noise, which biases an ARX fit, most in b.
A_RELATIVE_TOLERANCE = 0.005
B_RELATIVE_TOLERANCE = 0.03


def _config(tmp_path: Path, text: str = NO_DISTURBANCE_TOML) -> Path:
    path = tmp_path / "ufmd.toml"
    path.write_text(text)
    return path


def _excitation(**fields) -> Excitation:
    return Excitation.of(ExperimentConfig(**fields), PERIOD_S)


def _run_virtual(argv: list[str]) -> int:
    """`ufmd run ...` in this process (the parser and the daemon, no subprocess)."""
    args = parse(argv)
    return args.handler(args)


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {name: np.array([float(r[name]) for r in rows]) for name in rows[0]}


# -- the excitations ----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["prbs", "steps", "multisine", "chirp"])
def test_each_excitation_has_its_length_and_stays_within_its_amplitude(kind):
    volts = ExperimentConfig(kind=kind, amplitude_volts=1.5, duration_s=12.0).volts(PERIOD_S)
    assert len(volts) == 1200
    assert np.max(np.abs(volts)) == pytest.approx(1.5)
    assert np.all(np.abs(volts) <= 1.5 + 1e-12)


def test_the_prbs_holds_each_level_for_its_clock_and_steps_alternate():
    volts = ExperimentConfig(kind="prbs", clock_period_s=0.05, duration_s=10.0).volts(PERIOD_S)
    np.testing.assert_array_equal(volts, prbs(1000, 0.5, 5, seed=0))  # the one definition
    switches = np.flatnonzero(np.diff(volts)) + 1
    assert len(switches) > 10 and np.all(switches % 5 == 0)
    np.testing.assert_array_equal(steps(8, 1.0, 2), [1, 1, -1, -1, 1, 1, -1, -1])


def test_an_inverse_repeat_prbs_comes_back_to_zero_every_two_repeats():
    volts = prbs(4000, 1.0, hold_samples=2, seed=3, inverse_repeat=32)
    period = 2 * 32 * 2
    np.testing.assert_array_equal(volts[period // 2:period], -volts[:period // 2])
    running_sum = np.cumsum(volts)
    assert np.allclose(running_sum[period - 1::period], 0.0)
    np.testing.assert_array_equal(prbs(100, 1.0, 10, seed=1), prbs(100, 1.0, 10, seed=1, inverse_repeat=0))


def test_a_multisine_has_power_at_its_harmonics_only_and_a_chirp_sweeps_its_band():
    volts = multisine(1000, 1.0, PERIOD_S, 0.1, 2.0)  # one period: 10 s
    power = np.abs(np.fft.rfft(volts)) ** 2
    lines = np.flatnonzero(power > 1e-9 * power.max())
    np.testing.assert_array_equal(lines, np.arange(1, 21))  # the harmonics of 0.1 Hz up to 2 Hz
    sweep = chirp(2000, 1.0, PERIOD_S, 0.5, 4.0)
    crossings = np.flatnonzero(np.diff(np.signbit(sweep)))
    assert np.diff(crossings[:5]).mean() > 2 * np.diff(crossings[-5:]).mean()  # faster at the end


@pytest.mark.parametrize("fields, error", [
    ({"kind": "random"}, "kind = 'random': expected one of none, prbs"),
    ({"loop": "half"}, "loop = 'half'"),
    ({"amplitude_volts": 0.0}, "amplitude_volts = 0.0: expected > 0"),
    ({"low_hz": 5.0, "high_hz": 1.0}, "expected 0 < low_hz < high_hz"),
    ({"seed": -1}, "seed = -1: expected >= 0"),
    ({"inverse_repeat_clocks": -2}, "inverse_repeat_clocks = -2: expected 0"),
])
def test_a_malformed_experiment_is_refused_with_the_field(fields, error):
    with pytest.raises(ValueError, match=error):
        ExperimentConfig(**{"kind": "prbs", **fields})


@pytest.mark.parametrize("fields, error", [
    ({"kind": "prbs", "clock_period_s": 0.015}, "clock_period_s = 0.015 s is not a whole number of loop periods"),
    ({"kind": "chirp", "high_hz": 60.0}, "not below the Nyquist frequency 50 Hz"),
    ({"kind": "prbs", "duration_s": 86_400.0}, "expected 1 .. 1048576"),
])
def test_an_experiment_the_loop_period_cannot_play_is_refused(fields, error):
    with pytest.raises(ValueError, match=error):
        ExperimentConfig(**fields).volts(PERIOD_S)


def test_the_experiment_table_is_checked_with_the_configuration():
    with pytest.raises(ConfigError, match=r"x.toml: \[experiment\] clock_period_s = 0.025 s is not a whole number"):
        config_mod.parse('[experiment]\nkind = "prbs"\nclock_period_s = 0.025\n', "x.toml")
    limits = r"\[experiment\] experiment prbs ±6 V.* outside the output limits \[-5, 5\] V"
    with pytest.raises(ConfigError, match=limits):
        config_mod.parse('[experiment]\nkind = "prbs"\namplitude_volts = 6.0\n', "x.toml")
    assert config_mod.parse('[experiment]\nkind = "chirp"\n', "x.toml").experiment.kind == "chirp"


# -- the loop playing them -------------------------------------------------------------------------


def test_open_loop_the_output_is_the_excitation_and_the_pid_is_out_of_the_loop():
    system = sim_system()
    loop = system.loop
    excitation = _excitation(kind="prbs", amplitude_volts=0.5, clock_period_s=0.05, duration_s=5.0)
    reply = loop.inbox.put(SetExperiment(excitation.config))
    loop.apply_inbox()
    assert reply.ok and "from now" in reply.detail
    run_cycles(loop, 300)
    record = loop.telemetry.since(0)
    np.testing.assert_array_equal(record["u_volts"], excitation.volts[:300])
    np.testing.assert_array_equal(record["excitation_volts"], excitation.volts[:300])
    assert np.all(np.isnan(record["r_rad"])) and np.all(np.isnan(record["p_volts"]))
    assert system.hal.applied_volts == pytest.approx(excitation.volts[299], abs=0.005)  # through the DAC


def test_open_loop_the_experiment_ends_disarmed_with_the_output_safe():
    system = sim_system()
    loop = system.loop
    loop.inbox.put(SetExperiment(ExperimentConfig(kind="steps", amplitude_volts=0.5, clock_period_s=0.1,
                                                  duration_s=1.0)))
    loop.apply_inbox()
    run_cycles(loop, 150)
    record = loop.telemetry.since(0)
    assert loop.supervisor.state is State.IDLE and loop.excitation is None
    assert np.all(record["state"][:100] == State.RUNNING) and np.all(record["state"][100:] == State.IDLE)
    assert np.all(record["u_volts"][100:] == 0.0) and system.hal.output_is_safe
    assert np.all(np.isnan(record["excitation_volts"][100:]))
    events = [event.text for event in loop.events.take()[0]]
    assert "experiment steps done: disarmed, the output safe" in events


def test_closed_loop_the_excitation_is_added_to_the_pids_output():
    system = sim_system()
    loop = system.loop
    loop.inbox.put(SetExperiment(ExperimentConfig(kind="multisine", loop="closed", amplitude_volts=0.3,
                                                  duration_s=3.0)))
    loop.apply_inbox()
    run_cycles(loop, 400)
    record = loop.telemetry.since(0)
    played = slice(0, 300)
    pid = record["p_volts"] + record["i_volts"] + record["d_volts"]
    np.testing.assert_allclose(record["u_volts"][played], np.clip(pid + record["excitation_volts"], -5, 5)[played])
    assert np.all(np.isfinite(record["r_rad"]))  # the PID tracks the reference all along
    assert np.all(np.isnan(record["excitation_volts"][300:]))  # and alone once the experiment has ended
    np.testing.assert_allclose(record["u_volts"][300:], np.clip(pid, -5, 5)[300:])
    assert loop.supervisor.state is State.RUNNING


def test_an_experiment_set_before_the_start_plays_from_the_start():
    system = sim_system(running=False)
    loop = system.loop
    excitation = _excitation(kind="chirp", amplitude_volts=0.5, duration_s=2.0)
    reply = loop.inbox.put(SetExperiment(excitation.config))
    loop.apply_inbox()
    assert reply.ok and "from the next start" in reply.detail
    run_cycles(loop, 50)
    loop.arm_and_start()
    run_cycles(loop, 100)
    record = loop.telemetry.since(0)
    assert np.all(record["u_volts"][:50] == 0.0)
    np.testing.assert_array_equal(record["u_volts"][50:], excitation.volts[:100])


def test_the_cycle_allocates_nothing_that_stays_while_an_experiment_plays():
    system = sim_system()
    loop = system.loop
    loop.inbox.put(SetExperiment(ExperimentConfig(kind="prbs", amplitude_volts=0.2, duration_s=120.0)))
    loop.apply_inbox()
    run_cycles(loop, 500)  # warm: every path of the cycle has run
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        run_cycles(loop, 5000)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096, f"{grown} bytes kept over 5000 cycles"


# -- refused before they play -----------------------------------------------------------------------


def _running_outputs(system, cycles: int) -> np.ndarray:
    run_cycles(system.loop, cycles)
    return system.loop.telemetry.since(0)["u_volts"]


def test_an_experiment_beyond_the_output_limits_is_refused_and_leaves_the_loop_untouched():
    system, untouched = sim_system(), sim_system()
    run_cycles(system.loop, 100)
    run_cycles(untouched.loop, 100)
    loop = system.loop
    changes, state = loop.changes, loop.supervisor.state
    reply = loop.inbox.put(SetExperiment(ExperimentConfig(kind="prbs", amplitude_volts=20.0)))
    loop.apply_inbox()
    assert not reply.ok
    assert reply.detail == ("experiment prbs ±20 V, clock 0.05 s, seed 0, 60 s, open loop spans [-20, 20] V, outside "
                            "the output limits [-5, 5] V ([pid] output_min_volts, output_max_volts, inside the DAC's "
                            "range)")
    assert loop.excitation is None and loop.supervisor.state is state is State.RUNNING and loop.changes == changes
    np.testing.assert_array_equal(_running_outputs(system, 200), _running_outputs(untouched, 200))
    refused = ExperimentJudge(Config())(ExperimentConfig(kind="prbs", amplitude_volts=20.0), 0.0)
    assert refused == reply.detail  # the bus refuses it with the same words before it reaches the loop


def test_an_open_loop_experiment_predicted_to_leave_the_angle_limits_is_refused(tmp_path, capsys):
    """A plain PRBS of ±1 V on a 50 ms clock drifts the hub out of its limits within a minute:
    refused at start-up, with where and when the model says it would leave them."""
    with pytest.raises(ConfigError, match="^refused at start-up: experiment prbs ±1 V"):  # one line, exit status 2
        _run_virtual(["run", "--sim", "--virtual-time", "--config", str(_config(tmp_path)), "--experiment", "prbs",
                      "--amplitude-volts", "1", "--clock-period-s", "0.05", "--duration", "60"])
    assert capsys.readouterr().out == ""  # nothing ran
    experiment = ExperimentConfig(kind="prbs", amplitude_volts=1.0, clock_period_s=0.05)
    config = config_mod.parse(NO_DISTURBANCE_TOML, "x.toml")
    refused = ExperimentJudge(config)(experiment, 0.0)
    assert refused is not None and refused.startswith(
        "experiment prbs ±1 V, clock 0.05 s, seed 0, 60 s, open loop: the paper-fpa2 model predicts the hub angle at ")
    assert "outside [-1.3, 1.3] rad (the hub angle limits [-1.5, 1.5] rad less a margin of 0.2 rad)" in refused
    # Closed loop the PID holds the hub: the same excitation may play.
    assert ExperimentJudge(config)(dataclasses.replace(experiment, loop="closed"), 0.0) is None


def test_an_experiment_the_loops_period_cannot_play_is_refused_by_the_loop_with_the_reason():
    system = sim_system()
    loop = system.loop
    reply = loop.inbox.put(SetExperiment(ExperimentConfig(kind="steps", clock_period_s=0.015)))
    loop.apply_inbox()
    assert not reply.ok
    assert reply.detail == ("experiment steps ±0.5 V, each 0.015 s, 60 s, open loop: clock_period_s = 0.015 s is not "
                            "a whole number of loop periods (0.01 s)")
    assert loop.excitation is None and loop.supervisor.state is State.RUNNING
    assert ExperimentJudge(Config())(ExperimentConfig(kind="steps", clock_period_s=0.015), 0.0) == reply.detail


def test_the_start_up_refusal_is_one_line_and_nothing_runs(tmp_path):
    config = tmp_path / "ufmd.toml"
    config.write_text(NO_DISTURBANCE_TOML + '[experiment]\nkind = "prbs"\namplitude_volts = 1.0\n')
    with pytest.raises(ConfigError, match=r"^refused at start-up: experiment prbs ±1 V.*predicts the hub angle"):
        build_system(config_mod.load(config), virtual_time=True)


def test_the_prediction_is_what_the_simulated_rig_does():
    """The refused experiment, played anyway (past the judge), faults on the angle limit where
    the twin's model said it would cross them."""
    config = config_mod.parse(NO_DISTURBANCE_TOML, "x.toml")
    excitation = _excitation(kind="prbs", amplitude_volts=1.0, clock_period_s=0.05)
    model, disturbance = config_mod.twin_plant(config)
    predicted = predicted_angle_rad(excitation, model, 0.0, disturbance)
    limit = 1.5
    crossing = int(np.flatnonzero(np.abs(predicted) > limit)[0])
    system = build_system(config, virtual_time=True)
    system.hal.open()
    loop = system.loop
    loop.inbox.put(SetExperiment(excitation.config))
    loop.arm_and_start()
    loop.run(VirtualClock(), lambda: loop.supervisor.state is State.FAULT, 6000)
    assert loop.supervisor.state is State.FAULT and "outside [-1.5, 1.5] rad" in loop.supervisor.fault_reason
    assert abs(loop.cycle_index - 1 - crossing) <= 2  # the encoder's quantisation


def test_the_twin_predicts_the_drift_with_the_disturbance_it_has():
    excitation = _excitation(kind="prbs", amplitude_volts=0.2, clock_period_s=0.05, inverse_repeat_clocks=32)
    model, disturbance = config_mod.twin_plant(Config())  # the study's load step at 17 s
    assert angle_violation(excitation, model, SafetyConfig(), 0.0, NO_DISTURBANCE) is None
    refused = angle_violation(excitation, model, SafetyConfig(), 0.0, disturbance)
    assert refused is not None and "s in (from rest at +0.000 rad)" in refused
    assert angle_violation(excitation, model, SafetyConfig(), 1.25, NO_DISTURBANCE) is not None  # from where it stands


# -- a fault during an experiment ---------------------------------------------------------------


def test_a_fault_during_an_experiment_latches_and_makes_the_output_safe():
    system = sim_system(running=False)
    loop = system.loop
    loop.inbox.put(SetExperiment(ExperimentConfig(kind="steps", amplitude_volts=1.0, clock_period_s=0.2,
                                                  duration_s=30.0)))
    loop.arm_and_start()
    run_cycles(loop, 200)
    system.hal.faults.encoder_offset_rad = 0.5  # the encoder jumps by 0.5 rad
    run_cycles(loop, 300)
    record = loop.telemetry.since(0)
    faulted = int(np.flatnonzero(record["state"] == State.FAULT)[0])
    assert faulted == 200 and "jump" in loop.supervisor.fault_reason
    assert loop.supervisor.state is State.FAULT  # latched
    assert np.all(record["u_volts"][faulted:] == 0.0) and system.hal.output_is_safe
    assert np.all(np.isnan(record["excitation_volts"][faulted:]))
    assert loop.excitation is None  # the fault ended it: a reset and a start track the reference
    events = [event.text for event in loop.events.take()[0]]
    assert "experiment steps ended by the fault" in events
    system.hal.faults.encoder_offset_rad = 0.0
    loop.inbox.put(Reset())
    loop.apply_inbox()
    loop.arm_and_start()
    run_cycles(loop, 50)
    after = loop.telemetry.since(loop.telemetry.seq - 50)
    assert np.all(np.isfinite(after["r_rad"])) and np.all(np.isnan(after["excitation_volts"]))


# -- over the wire ----------------------------------------------------------------------------------


def test_cmd_experiment_is_validated_like_cmd_reference():
    arguments, requester = parse_command_request("experiment", {
        "v": 1, "kind": "prbs", "amplitude_volts": 1, "clock_period_s": 0.02, "seed": 3, "requester": "alice"})
    assert requester == "alice"
    assert command_request("experiment", arguments) == {
        "command": "experiment", "experiment": {"kind": "prbs", "amplitude_volts": 1.0, "clock_period_s": 0.02,
                                                "seed": 3}}
    with pytest.raises(MessageError, match="experiment: missing field kind"):
        parse_command_request("experiment", {"v": 1, "amplitude_volts": 1.0})
    with pytest.raises(MessageError, match="unknown field.* amplitude_rad"):
        parse_command_request("experiment", {"v": 1, "kind": "prbs", "amplitude_rad": 1.0})
    with pytest.raises(MessageError, match="experiment: expected a payload"):
        parse_command_request("experiment", None)
    with pytest.raises(MessageError, match="experiment seed = 1.5: expected an integer"):
        command_request("experiment", {"kind": "prbs", "seed": 1.5})


# -- the experiment, end to end in virtual time ----------------------------------------------------


def test_an_open_loop_prbs_run_identifies_back_the_simulated_rigs_model(tmp_path):
    from ufmd.ident.data import Selection, load
    from ufmd.ident.sweep import SweepOptions, run_sweep
    from ufmd.ident.validation import Split

    recording = tmp_path / "run.csv"
    code = _run_virtual(["run", "--sim", "--virtual-time", "--config", str(_config(tmp_path)), *IDENTIFICATION,
                         "--record", str(recording)])
    assert code == 0
    record = _read_csv(recording)
    assert len(record["t_s"]) == 6000 and np.all(record["state"] == State.RUNNING)
    np.testing.assert_array_equal(record["u_volts"], record["excitation_volts"])  # what the motor got
    assert set(np.unique(record["u_volts"])) == {-2.0, 2.0} and np.all(np.isnan(record["r_rad"]))
    assert np.max(np.abs(record["y_rad"])) < 1.3

    data = load(recording, Selection(input="u_volts", output="y_rad"))
    result = run_sweep(data, SweepOptions(orders=(2,), methods=("ls",), split=Split(sample=None, fraction=0.7)))
    assert result.warnings == ()  # open loop: no feedback in the data
    row = result.rows[0]
    model = row.estimate.model
    np.testing.assert_allclose(model.a, PAPER_FPA2.a, rtol=A_RELATIVE_TOLERANCE)
    np.testing.assert_allclose(model.b, PAPER_FPA2.b, rtol=B_RELATIVE_TOLERANCE)
    assert model.dc_gain() == pytest.approx(PAPER_FPA2.dc_gain(), rel=0.01)
    assert row.validation.free_run_fit_percent >= 95.0  # on the last 30 %, simulated from rest
    assert math.isclose(data.ts_s, PERIOD_S, rel_tol=1e-6)


def test_a_run_with_skipped_cycles_and_missed_reads_identifies_back_on_its_grid(tmp_path):
    """On a loaded PC the loop skips the slots a late wake passed (no row; the DAC holds its
    output) and a read may bring no sample (a row with y NaN). Identification puts the run back
    on the loop's grid and leaves those outputs out of every score, instead of refusing the run
    as "not uniformly sampled"."""
    from ufmd.ident.data import Selection, load
    from ufmd.ident.sweep import SweepOptions, run_sweep
    from ufmd.ident.validation import Split
    from ufmd.store import write_recording

    system = build_system(config_mod.load(_config(tmp_path)), virtual_time=True)
    system.hal.open()
    loop = system.loop
    loop.arm_and_start()
    experiment = ExperimentConfig(kind="prbs", amplitude_volts=2.0, clock_period_s=0.02, inverse_repeat_clocks=32,
                                  duration_s=60.0)  # IDENTIFICATION's
    reply = loop.inbox.put(SetExperiment(experiment))
    loop.apply_inbox()
    assert reply.ok, reply.detail
    clock, read, faults = VirtualClock(), system.hal.read, system.hal.faults
    stalls, misses = set(range(500, 6000, 373)), set(range(611, 6000, 419))

    def loaded_read(cycle_t_s):
        if loop.cycle_index in stalls:
            clock.advance(loop.period_ns * 5 // 2)  # this cycle ends 1.5 periods into the next slot
        if loop.cycle_index in misses:
            faults.read_timeout()
        else:
            faults.clear()
        return read(cycle_t_s)

    system.hal.read = loaded_read
    loop.run(clock, lambda: False, max_cycles=6000)
    rows = loop.telemetry.since(0)
    skipped = loop.stats.missed_periods
    assert skipped >= len(stalls) and len(rows["t_s"]) == 6000 - skipped
    assert np.count_nonzero(rows["missed"]) == len(misses) and np.all(rows["state"] == State.RUNNING)
    recording = tmp_path / "run.csv"
    write_recording(recording, rows, "a loaded run")

    data = load(recording, Selection(input="u_volts", output="y_rad"))
    assert data.samples == 6000 and math.isclose(data.ts_s, PERIOD_S, rel_tol=1e-6)
    assert data.unmeasured_samples == skipped + len(misses)
    assert data.unmeasured == f"{skipped} cycle(s) the loop skipped, the input held; {len(misses)} cycle(s) without a sample"
    grid = np.rint(rows["t_s"] / PERIOD_S).astype(int)
    np.testing.assert_array_equal(data.u[grid], rows["u_volts"])
    gap = np.flatnonzero(np.diff(grid) > 1)[0]
    assert data.u[grid[gap] + 1] == rows["u_volts"][gap]  # the skipped cycle: the output written before it
    assert np.isnan(data.y[grid[gap] + 1]) and np.all(np.isnan(data.y[grid[rows["missed"] == 1]]))

    result = run_sweep(data, SweepOptions(orders=(2,), methods=("ls",), split=Split(sample=None, fraction=0.7)))
    row = result.rows[0]
    np.testing.assert_allclose(row.estimate.model.a, PAPER_FPA2.a, rtol=A_RELATIVE_TOLERANCE)
    np.testing.assert_allclose(row.estimate.model.b, PAPER_FPA2.b, rtol=B_RELATIVE_TOLERANCE)
    assert row.validation.free_run_fit_percent >= 95.0 and np.isfinite(row.validation.validation_mse)
    assert row.validation.correlation.samples < 1800  # the residual tests count the measured ones


# -- over Zenoh (starts a daemon) -------------------------------------------------------------------


def test_zenoh_cmd_experiment_is_judged_played_and_shown_in_telemetry(tmp_path):
    with running_daemon(tmp_path, "--config", str(_config(tmp_path))) as daemon, daemon.client() as client:
        # RUNNING is said before the first cycle: until a sample came, an open-loop experiment
        # is refused because the hub angle is not known
        wait_for(lambda: client.status()["cycle"] > 0, 10.0, "the loop's first cycles")
        refused = client.command("experiment", {"kind": "prbs", "amplitude_volts": 20.0})
        assert refused["ok"] is False and "outside the output limits [-5, 5] V" in refused["reason"]
        drifting = client.command("experiment", {"kind": "prbs", "amplitude_volts": 3.0, "clock_period_s": 0.05})
        assert drifting["ok"] is False and "model predicts the hub angle at" in drifting["reason"]
        assert client.status()["state"] == "RUNNING" and client.status()["experiment"] == ""  # untouched

        subscriber = client.subscribe_telemetry()
        answer = client.command("experiment", {"kind": "prbs", "amplitude_volts": 2.0, "clock_period_s": 0.02,
                                               "inverse_repeat_clocks": 32, "duration_s": 3.0})
        assert answer["ok"], answer
        assert answer["detail"].startswith("experiment prbs ±2 V, clock 0.02 s")
        assert answer["detail"].endswith("from now")
        started_s = answer["cycle"] * 0.01

        def played():
            sample = subscriber.try_recv()
            batch = client.decode_sample(sample) if sample is not None else None
            if batch is None or batch["t"][-1] < started_s:
                return None
            return [(u, x) for t, u, x in zip(batch["t"], batch["u"], batch["excitation"]) if t >= started_s]

        samples = wait_for(played, 10.0, "telemetry of the experiment")
        assert samples and all(u == x and abs(x) == 2.0 for u, x in samples)
        def ended():
            status = client.status()
            return status if status["state"] == "IDLE" and status["experiment"] == "" else None

        assert wait_for(ended, 15.0, "the open-loop experiment's end, disarmed")["output_volts"] == 0.0
    audit = [json.loads(line) for line in (tmp_path / "state" / "audit.jsonl").read_text().splitlines()]
    experiments = [r for r in audit if r["key"].endswith("/cmd/experiment")]
    assert [r["result"] for r in experiments] == ["rejected", "rejected", "accepted"]
    assert experiments[2]["arguments"]["inverse_repeat_clocks"] == 32
