"""Tuning on the study's model with the study's settings, and what the tuner must survive."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from daemon_process import REPO, running_daemon
from ufmd import messages
from ufmd.arx import PAPER_FPA2
from ufmd.config import load_gains_file
from ufmd.pid import HEURISTIC_GAINS, PAPER_FPA_GAINS, GainBounds, PidConfig
from ufmd.safety import SafetyConfig
from ufmd.tune.closed_loop import Rig, Scenario, simulate
from ufmd.tune.objective import DIVERGED_COST, Objective
from ufmd.tune.report import compare
from ufmd.tune.tuner import TuneSettings, population_cost, tune

RIG = Rig.like_sim(PAPER_FPA2)
SCENARIO = Scenario()


@pytest.fixture(scope="module")
def fpa_result():
    return tune(RIG, SCENARIO, TuneSettings(method="fpa", seed=1))


def test_fpa_at_the_papers_settings_beats_the_papers_gains_and_both_beat_the_heuristic(fpa_result):
    objective = Objective()
    rows, _ = compare(RIG, SCENARIO, objective, {
        "heuristic": HEURISTIC_GAINS, "paper FPA": PAPER_FPA_GAINS, "tuned": fpa_result.gains})
    heuristic, paper, tuned = rows
    assert fpa_result.evaluations == 10 * 151
    assert tuned.objective <= paper.objective
    for row in (paper, tuned):
        assert row.positive.overshoot_percent < heuristic.positive.overshoot_percent
        assert row.negative.overshoot_percent < heuristic.negative.overshoot_percent
    assert tuned.objective == pytest.approx(fpa_result.cost, rel=1e-12)
    assert np.all(np.diff(fpa_result.best_cost_per_generation) <= 0)  # the best never gets worse
    np.testing.assert_allclose(fpa_result.best_gains_per_generation[-1],
                               [fpa_result.gains.kp, fpa_result.gains.ki, fpa_result.gains.kd])


def test_tuning_is_reproducible_with_a_seed(fpa_result):
    again = tune(RIG, SCENARIO, TuneSettings(method="fpa", seed=1))
    assert again.gains == fpa_result.gains
    np.testing.assert_array_equal(again.best_cost_per_generation, fpa_result.best_cost_per_generation)
    other = tune(RIG, SCENARIO, TuneSettings(method="fpa", seed=2))
    assert other.gains != fpa_result.gains


def test_csa_tunes_too_and_beats_the_heuristic():
    result = tune(RIG, SCENARIO, TuneSettings(method="csa", seed=1))
    cost = population_cost(RIG, SCENARIO, Objective())
    heuristic = cost(np.array([[HEURISTIC_GAINS.kp, HEURISTIC_GAINS.ki, HEURISTIC_GAINS.kd]]))[0]
    assert result.cost < heuristic


def test_an_unstable_candidate_costs_a_large_finite_value_and_cannot_poison_the_population():
    # Without output or safety limits a large negative Kp runs away; its neighbours must not notice.
    limitless = SafetyConfig(hub_angle_min_rad=-1e9, hub_angle_max_rad=1e9, max_hub_speed_rad_s=1e12)
    unbounded = dataclasses.replace(RIG, dac_range_volts=(-1e12, 1e12), dac_bits=0, safety=limitless,
                                    accel_range_mps2=float("inf"))
    scenario = Scenario(pid=PidConfig(output_min_volts=-1e12, output_max_volts=1e12))
    cost = population_cost(unbounded, scenario, Objective(overshoot_weight=1.0, saturation_weight=1.0))
    population = np.array([[6.0, 4.4613, 0.5], [-900.0, 0.0, 0.0], [3.0, 3.0, 0.8]])
    values = cost(population)
    assert np.all(np.isfinite(values)) and values[1] == DIVERGED_COST
    np.testing.assert_array_equal(values[[0, 2]], cost(population[[0, 2]]))
    # A search whose box is mostly unstable still ends on a stable, finite optimum.
    settings = TuneSettings(bounds=GainBounds(kp=(-900.0, 20.0), ki=(0.0, 20.0), kd=(0.0, 2.0)), seed=3)
    result = tune(unbounded, scenario, dataclasses.replace(settings, objective=Objective()))
    assert np.isfinite(result.cost) and result.cost < DIVERGED_COST
    assert not simulate(unbounded, scenario, [[result.gains.kp, result.gains.ki, result.gains.kd]]).failed[0]


def test_the_tuned_gains_run_on_the_simulated_rig_without_a_fault(fpa_result):
    from rig import run_cycles, sim_system
    from ufmd.safety import State

    system = sim_system(gains=fpa_result.gains)
    run_cycles(system.loop, 2100)
    assert system.loop.supervisor.state is State.RUNNING, system.loop.supervisor.fault_reason


def test_ufmd_tune_writes_the_gains_file_report_and_figures_and_pushes(tmp_path):
    out = tmp_path / "tune"
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        result = subprocess.run(
            [sys.executable, "-m", "ufmd", "tune", "--method", "fpa", "--generations", "20", "--out", str(out),
             "--push", "--connect", daemon.endpoint],
            capture_output=True, text=True, timeout=120, cwd=REPO,
        )
        assert result.returncode == 0, result.stderr
        gains = load_gains_file(out / "gains.toml")
        assert client.gains()["gains"] == messages.gains_map(gains)
    for name in ("summary.md", "summary.json", "responses.png", "voltage.png", "convergence.png", "gains_convergence.png"):
        assert (out / name).stat().st_size > 0, name
    table = (out / "summary.md").read_text()
    assert "| heuristic | 3 | 3 | 0.8 |" in table and "| paper FPA | 6 | 4.461 | 0.5 |" in table
    assert "pushed: active from cycle" in result.stdout


def test_the_daemon_starts_from_a_tuned_gains_file(tmp_path):
    gains_file = tmp_path / "gains.toml"
    gains_file.write_text("[gains]\nkp = 5.5\nki = 4.0\nkd = 0.55\n")
    result = subprocess.run(
        [sys.executable, "-m", "ufmd", "run", "--sim", "--virtual-time", "--duration", "2", "--gains", str(gains_file)],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )
    assert result.returncode == 0, result.stderr
    assert "gains Kp=5.5 Ki=4 Kd=0.55" in result.stdout
