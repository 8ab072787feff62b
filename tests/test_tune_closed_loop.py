"""The tuner's batched closed loop is the daemon's loop on the simulated rig, to the last bit, faults
included."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from daemon_process import REPO
from hal_sim.simhal import SimRigConfig
from rig import run_cycles, sim_system
from ufmd.arx import PAPER_FPA2, ArxModel
from ufmd.pid import HEURISTIC_GAINS, PAPER_FPA_GAINS, PidConfig, PidGains
from ufmd.safety import SafetyConfig, State
from ufmd.tune.closed_loop import Rig, Scenario, simulate


def daemon_trajectory(gains, pid: PidConfig, cycles: int):
    system = sim_system(gains=gains, pid=pid, backend_tables={"sim": {"accel_noise_mps2": 0.0}})
    run_cycles(system.loop, cycles)
    record = system.loop.telemetry.since(0)
    return record["y_rad"], record["u_volts"]


@pytest.mark.parametrize("anti_windup", ["back-calculation", "clamp", "none"])
@pytest.mark.parametrize("derivative_on", ["measurement", "error"])
def test_the_population_gives_the_daemons_trajectory(anti_windup, derivative_on):
    pid = PidConfig(anti_windup=anti_windup, derivative_on=derivative_on, output_min_volts=-2.0, output_max_volts=2.0)
    sim = SimRigConfig(accel_noise_mps2=0.0)
    gain_sets = [PAPER_FPA_GAINS, HEURISTIC_GAINS, dataclasses.replace(PAPER_FPA_GAINS, kp=15.0)]
    run = simulate(Rig.like_sim(PAPER_FPA2, sim), Scenario(pid=pid), np.array([[g.kp, g.ki, g.kd] for g in gain_sets]))
    for row, gains in enumerate(gain_sets):
        y, u = daemon_trajectory(gains, pid, 2100)
        np.testing.assert_array_equal(run.y_rad[row], y)  # to the bit
        np.testing.assert_array_equal(run.u_volts[row], u)
    assert np.any(np.abs(run.u_volts) == 2.0)  # the saturation was exercised


def test_an_ideal_rig_without_feedback_is_the_models_simulation():
    model = ArxModel(a=(-0.9,), b=(0.5,))
    rig = Rig(model, disturbance=dataclasses.replace(Rig(model).disturbance, shape="none"))
    run = simulate(rig, Scenario(pid=PidConfig(derivative_filter_s=0.0)), np.array([[1.0, 0.0, 0.0]]))
    # With kp only: u = r - y; check the recursion by hand on the first samples.
    y = run.y_rad[0]
    r = run.r_rad
    for k in range(1, 200):
        assert y[k] == pytest.approx(0.9 * y[k - 1] + 0.5 * (r[k - 1] - y[k - 1]), abs=1e-12)


def test_a_diverging_candidate_is_marked_and_does_not_touch_the_others():
    limitless = SafetyConfig(hub_angle_min_rad=-1e9, hub_angle_max_rad=1e9, max_hub_speed_rad_s=1e12)
    rig = Rig(PAPER_FPA2, dac_range_volts=(-1e9, 1e9), safety=limitless)
    gains = np.array([[6.0, 4.4613, 0.5], [-500.0, 0.0, 0.0], [3.0, 3.0, 0.8]])
    pid = PidConfig(output_min_volts=-1e9, output_max_volts=1e9)
    run = simulate(rig, Scenario(pid=pid), gains)
    assert list(run.diverged) == [False, True, False] and not run.faulted.any()
    alone = simulate(rig, Scenario(pid=pid), gains[[0, 2]])
    np.testing.assert_array_equal(run.y_rad[[0, 2]], alone.y_rad)


@pytest.mark.parametrize(
    "gains, sim, safety, reason",
    [
        (PidGains(17.1, 20.0, 0.8), {}, SafetyConfig(), "accelerometer saturated"),
        (PAPER_FPA_GAINS, {}, SafetyConfig(hub_angle_min_rad=-0.31, hub_angle_max_rad=0.31, reference_margin_rad=0.0),
         "outside [-0.31, 0.31] rad"),  # the overshoot of the first step
        (PAPER_FPA_GAINS, {}, SafetyConfig(max_hub_speed_rad_s=0.5), "hub angle jumped"),
        (PAPER_FPA_GAINS, {"encoder_counts_per_rev": 64}, SafetyConfig(stuck_s=0.03, stuck_min_volts=0.5),
         "encoder stuck"),  # a coarse encoder lags the first step
    ],
    ids=["accelerometer", "angle-limits", "jump", "stuck-encoder"],
)
def test_gains_that_trip_a_check_fault_the_candidate_where_the_daemon_faults(gains, sim, safety, reason):
    system = sim_system(gains=gains, safety=safety, backend_tables={"sim": {"accel_noise_mps2": 0.0, **sim}})
    run_cycles(system.loop, 2100)
    record = system.loop.telemetry.since(0)
    assert system.loop.supervisor.state is State.FAULT
    assert reason in system.loop.supervisor.fault_reason
    fault_cycle = int(np.argmax(record["state"] == State.FAULT))
    rig = Rig.like_sim(PAPER_FPA2, SimRigConfig(accel_noise_mps2=0.0, **sim), safety)
    run = simulate(rig, Scenario(), np.array([[gains.kp, gains.ki, gains.kd]]))
    assert run.faulted[0] and not run.diverged[0]
    assert int(np.argmax(np.isnan(run.y_rad[0]))) == fault_cycle
    np.testing.assert_array_equal(run.y_rad[0, :fault_cycle], record["y_rad"][:fault_cycle])
    np.testing.assert_array_equal(run.u_volts[0, :fault_cycle], record["u_volts"][:fault_cycle])


def test_the_tuner_compiles_the_very_step_functions_of_the_daemon_and_the_simulated_rig():
    import hal_sim.flex
    import ufmd.checks
    import ufmd.pid
    import ufmd.rig_model
    from ufmd.tune import closed_loop

    laws = {
        "_pid_step": ufmd.pid.pid_step, "_flex_step": hal_sim.flex.flex_step,
        "_check_sample": ufmd.checks.check_sample, "_encoder_angle_rad": ufmd.rig_model.encoder_angle_rad,
        "_accel_reading": ufmd.rig_model.accel_reading, "_dac_output_volts": ufmd.rig_model.dac_output_volts,
        "_arx_step": ufmd.rig_model.arx_step,
    }
    for name, law in laws.items():
        assert getattr(closed_loop, name).py_func is law, name


TUNER_FAULTS = """
import numpy as np, ufmd
from ufmd.arx import PAPER_FPA2
from ufmd.tune.closed_loop import Rig, Scenario, simulate
assert ufmd.__file__.startswith({root!r}), ufmd.__file__
print(bool(simulate(Rig.like_sim(PAPER_FPA2), Scenario(), np.array([[6.0, 4.4613, 0.5]])).faulted[0]))
"""


def test_a_check_edited_in_its_own_module_reaches_the_tuner_through_numbas_cache(tmp_path):
    """numba's cache of the closed loop must not keep the check as it was before the edit."""
    for package in ("ufmd", "hal_sim", "drivers"):
        shutil.copytree(REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))

    def tuner_faults() -> bool:
        result = subprocess.run(
            [sys.executable, "-c", TUNER_FAULTS.format(root=str(tmp_path))], capture_output=True, text=True,
            timeout=300, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(tmp_path)},
        )
        assert result.returncode == 0, result.stderr
        return result.stdout.split()[-1] == "True"

    assert not tuner_faults()  # compiled and cached
    checks = tmp_path / "ufmd" / "checks.py"
    source = checks.read_text()
    edited = source.replace("    if not math.isfinite(angle_rad):\n", "    if t_s > 1.0 or not math.isfinite(angle_rad):\n", 1)
    assert edited != source
    checks.write_text(edited)  # a new check: no sample after 1 s is good
    assert tuner_faults()
