"""`ufmd report` on runs the tests record in virtual time: the study's Table 35.3 with the
daemon's own definitions, the figures, and the warnings (gains on the tuning box's bounds, an
output at its limit), in process."""

from __future__ import annotations

import json

import numpy as np
import pytest

from recording_desk import Desk, recorded_run
from rig import run_cycles
from ufmd import metrics
from ufmd.cli import main
from ufmd.inbox import SetGains
from ufmd.pid import HEURISTIC_GAINS, PAPER_FPA_GAINS, GainBounds, PidConfig, PidGains
from ufmd.run_files import RunError, find_run
from ufmd.reference import ReferenceConfig, bang_bang
from ufmd.report.analysis import amplitude_spectrum, analyse, bound_warnings, saturation_warnings
from ufmd.report.figures import FIGURES
from ufmd.tune.tuner import DEFAULT_TUNING_BOUNDS

BANG_BANG_CYCLES = 2100  # the study's 21 s at 100 Hz
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The heuristic gains' run and the study's FPA gains' run, recorded in one state directory."""
    tmp = tmp_path_factory.mktemp("runs")
    state_dir, heuristic = recorded_run(tmp, BANG_BANG_CYCLES, "heuristic", gains=HEURISTIC_GAINS)
    _, fpa = recorded_run(tmp, BANG_BANG_CYCLES, "FPA", gains=PAPER_FPA_GAINS)
    return state_dir, heuristic, fpa


def test_a_runs_metrics_are_the_daemons_summary_of_the_same_cycles(two_runs):
    _, heuristic, _ = two_runs
    analysis = analyse(heuristic, DEFAULT_TUNING_BOUNDS)
    trace = analysis.trace
    horizon = trace.t_s[-1] + trace.period_s
    expected = metrics.tracking_summary(trace.t_s, trace.r_rad, trace.y_rad, bang_bang().segments(horizon))
    assert analysis.per_pulse
    assert [m.segment for m in analysis.summary.segments] == pytest.approx([m.segment for m in expected.segments])
    assert analysis.summary == expected
    first_pulse = analysis.summary.segments[1]
    assert first_pulse.segment.target_rad == 0.3 and first_pulse.overshoot_percent == pytest.approx(21, abs=2)


def test_the_report_tables_the_runs_pulses_and_improvement_over_the_first(two_runs, tmp_path, capsys):
    state_dir, heuristic, fpa = two_runs
    out = tmp_path / "report"
    assert main(["report", heuristic.run_id, fpa.run_id, "--out", str(out), "--state-dir", str(state_dir)]) == 0
    printed = capsys.readouterr()
    record = json.loads((out / "summary.json").read_text())
    base, tuned = (run["row"] for run in record["runs"])
    assert base["mse_improvement_percent"] == 0.0
    assert tuned["positive"]["overshoot_percent"] < base["positive"]["overshoot_percent"]  # 12 % against 21 %
    assert tuned["overshoot_improvement_percent"] > 0 and tuned["negative"] is not None
    expected = 100 * (base["mse_rad2"] - tuned["mse_rad2"]) / base["mse_rad2"]
    assert tuned["mse_improvement_percent"] == pytest.approx(expected)
    table = (out / "summary.md").read_text()
    assert "| run | Kp | Ki | Kd | overshoot + pulse (%)" in table and f"| {fpa.run_id} (FPA) | 6 | 4.461 | 0.5 |" in table
    assert printed.out.startswith(table)
    # the study's FPA gains have Kd on the tuning box's lower bound (0.5); the heuristic's none
    assert f"warning: {fpa.run_id}: Kd = 0.5 sits on the lower bound" in printed.err
    assert f"{heuristic.run_id}: K" not in printed.err
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == PNG_SIGNATURE, name


def test_an_output_clipped_to_its_limits_is_warned_of(tmp_path):
    state_dir, run = recorded_run(tmp_path, 800, pid=PidConfig(output_min_volts=-0.5, output_max_volts=0.5))
    warnings = analyse(run, DEFAULT_TUNING_BOUNDS).warnings
    assert any("the PID's output is clipped to the [pid] limits [-0.5, 0.5] V in" in w for w in warnings), warnings


def test_a_reference_that_is_not_piecewise_constant_gets_its_mse_only(tmp_path):
    sine = ReferenceConfig(kind="sine", amplitude_rad=0.2, frequency_hz=0.5)
    _, run = recorded_run(tmp_path, 400, reference=sine)
    analysis = analyse(run, DEFAULT_TUNING_BOUNDS)
    assert not analysis.per_pulse and analysis.summary.segments == ()
    assert analysis.summary.mse_rad2 > 0
    assert any("not piecewise constant" in w for w in analysis.warnings)


def test_a_run_that_never_ran_is_refused_with_the_reason(tmp_path, capsys):
    state_dir, run = recorded_run(tmp_path, 0)
    with pytest.raises(RunError, match="fewer than 2 cycles RUNNING"):
        analyse(run, DEFAULT_TUNING_BOUNDS)
    assert main(["report", run.run_id, "--out", str(tmp_path / "r"), "--state-dir", str(state_dir)]) == 2
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("gains, bound", [
    (PidGains(2.0, 5.0, 1.0), "Kp = 2 sits on the lower bound"), (PidGains(4.0, 20.0, 1.0), "Ki = 20 sits on the upper"),
    (PidGains(4.0, 5.0, 1.0), None),
])
def test_a_gain_on_a_bound_of_the_box_is_named(gains, bound):
    found = bound_warnings(gains, GainBounds())
    assert (found[0].startswith(bound) and len(found) == 1) if bound else found == []


def test_an_output_at_the_dac_limit_is_counted_with_its_longest_stretch():
    u = np.array([0.0, 5.0, 5.0, 5.0, 1.0, -5.0, 0.0, 0.0, 0.0, 0.0])
    meta = {"dac_range_volts": [-5.0, 5.0], "output_limits_volts": [-5.0, 5.0]}
    (warning,) = saturation_warnings(u, np.zeros(len(u)), meta, 0.01)
    assert "at the DAC limit ([-5, 5] V) in 4 of 10 cycles (40.0 %), the longest stretch 0.03 s" in warning
    assert saturation_warnings(np.zeros(10), np.zeros(10), meta, 0.01) == []


def test_the_spectrum_shows_a_sine_at_its_frequency_and_amplitude():
    t = np.arange(4000) * 0.001
    frequency, amplitude = amplitude_spectrum(2.0 * np.sin(2 * np.pi * 50.0 * t) + 1.0, 0.001)
    assert frequency[np.argmax(amplitude)] == pytest.approx(50.0, abs=0.3)
    assert amplitude.max() == pytest.approx(2.0, rel=0.02)


def test_gains_changed_within_the_run_are_said_and_the_table_names_the_last(tmp_path):
    desk = Desk(tmp_path)
    try:
        assert desk.record("start")["ok"]
        desk.loop.arm_and_start()
        run_cycles(desk.loop, 300)
        desk.loop.inbox.put(SetGains(HEURISTIC_GAINS))
        run_cycles(desk.loop, 300)
        stopped = desk.record("stop")
    finally:
        desk.close()
    run = find_run(desk.state_dir, stopped["run"]["id"])
    assert run.meta["at_end"]["gains"] == {"kp": 3.0, "ki": 3.0, "kd": 0.8}
    analysis = analyse(run, DEFAULT_TUNING_BOUNDS)
    assert analysis.gains == HEURISTIC_GAINS
    assert any("the gains changed while it ran (revisions 0, 1)" in w for w in analysis.warnings)
