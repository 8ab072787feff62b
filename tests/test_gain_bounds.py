"""The shipped gain bounds are gains the simulated rig survives: no gain set inside them, on a
grid over the box, makes the supervisor trip on the shipped configuration (the tuner's batched
closed loop, which is the daemon's loop to the bit: tests/test_tune_closed_loop.py), and the
daemon's own loop survives the box's corners. What lies outside is refused; what the configured
model predicts to trip is warned of in the reply (tests/test_bus.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ufmd.arx import load_model
from ufmd.config import load
from ufmd.pid import GainBounds, PidGains
from ufmd.predict import TripPredictor
from ufmd.reference import ReferenceConfig
from ufmd.tune.closed_loop import Rig, Scenario, simulate

from daemon_process import REPO

SHIPPED = load(REPO / "systemd" / "ufmd-sim.toml")


def grid(bounds: GainBounds, points: int) -> np.ndarray:
    axes = [np.linspace(*getattr(bounds, name), points) for name in ("kp", "ki", "kd")]
    return np.array(list(itertools.product(*axes)))


def test_the_shipped_bounds_are_the_defaults():
    assert SHIPPED.gain_bounds == GainBounds()


@pytest.mark.parametrize("reference", [ReferenceConfig(), ReferenceConfig(kind="square")], ids=lambda r: r.kind)
def test_every_gain_set_in_the_bounds_survives_the_simulated_rig(reference):
    rig = Rig.like_sim(load_model(SHIPPED.backend_tables.get("sim", {}).get("model", "paper-fpa2")), safety=SHIPPED.safety)
    scenario = Scenario(reference.build(), 21.0, SHIPPED.pid, SHIPPED.loop.period_s)
    gains = grid(SHIPPED.gain_bounds, 12)
    failed = simulate(rig, scenario, gains).failed
    assert not failed.any(), gains[failed][:10]


def test_the_daemons_own_loop_survives_the_corners_of_the_bounds():
    predict = TripPredictor(SHIPPED)
    for corner in grid(SHIPPED.gain_bounds, 2):
        prediction = predict(PidGains(*corner))
        assert prediction.warning == "" and prediction.note.startswith("no fault in 21 s"), (corner, prediction)


def test_just_outside_the_bounds_the_model_predicts_a_trip():
    """The box is not a formality: a stiffer Kp without more Kd trips the tip accelerometer."""
    prediction = TripPredictor(SHIPPED)(PidGains(9.0, 5.0, 0.5))
    assert "accelerometer saturated" in prediction.warning
