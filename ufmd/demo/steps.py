"""The demo's steps, each a function of what the earlier ones found: an excitation run on the
rig, identification (LS, CSA, FPA, orders 2-10), tuning on the identified model (the heuristic
against FPA), and two recorded tracking runs with the gains pushed over Zenoh."""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from ufmd.arx import ArxModel, ModelWarning, load_model
from ufmd.demo.rig import DemoError, DemoRig
from ufmd.ident.data import load
from ufmd.ident.sweep import SweepOptions, SweepResult, SweepRow, run_sweep
from ufmd.ident.validation import Split
from ufmd.pid import HEURISTIC_GAINS, PidGains
from ufmd.progress import Progress
from ufmd.reference import ExperimentConfig, bang_bang
from ufmd.run_files import Run, find_run
from ufmd.tune.session import Tuning, tune_and_write
from ufmd.tune.tuner import TuneSettings

#: The share of the excitation run identification estimates on; validation is the rest.
ESTIMATION_FRACTION = 0.7
#: Headroom over a run's own length for the daemon to get through it.
RUN_SLACK_S = 10.0


#: The study's tracking run: the bang-bang reference's own length (21 s).
STUDY_RUN_S = float(bang_bang().duration_s)  # type: ignore[arg-type]

#: The excitation the README identifies paper-fpa2 back from: a PRBS of ±2 V on a 20 ms clock,
#: repeated with the sign reversed every 32 clocks so that the near-integrator comes back; 16 s,
#: so that it ends before the study's disturbance steps in (17 s into a run).
DEMO_EXCITATION = ExperimentConfig(kind="prbs", loop="open", amplitude_volts=2.0, duration_s=16.0,
                                   clock_period_s=0.02, inverse_repeat_clocks=32)


@dataclass(frozen=True)
class DemoOptions:
    """`seed` draws the excitation's levels, and seeds the searches and the tuning."""

    seed: int = 1
    excitation: ExperimentConfig = DEMO_EXCITATION
    tracking_s: float = STUDY_RUN_S

    def __post_init__(self) -> None:
        if not self.tracking_s > 0:
            raise ValueError(f"tracking_s = {self.tracking_s!r}: expected a number > 0")

    @classmethod
    def of(cls, seed: int, excitation_s: float, tracking_s: float) -> DemoOptions:
        return cls(seed, replace(DEMO_EXCITATION, duration_s=excitation_s, seed=seed), tracking_s)


@dataclass(frozen=True)
class Recorded:
    """A run the daemon recorded, and what its replies said about it."""

    run: Run
    label: str
    lost: int
    gains_reply: dict[str, Any] | None = None


def excitation_run(rig: DemoRig, options: DemoOptions) -> Recorded:
    """Open loop: the motor voltage is the PRBS, every supervisor check active; the daemon
    disarms by itself after the last value."""
    excitation = options.excitation
    label = f"excitation: {excitation.describe()}"
    rig.command("experiment", **asdict(excitation))
    started = rig.command("record", action="start", label=label)
    rig.command("arm")
    rig.command("start")
    rig.wait_for(lambda s: s["state"] == "IDLE", excitation.duration_s + RUN_SLACK_S, "end of the excitation")
    return _stop_recording(rig, started, label)


def tracking_run(rig: DemoRig, name: str, gains: PidGains, options: DemoOptions, period_s: float) -> Recorded:
    """The gains pushed over Zenoh, then the study's bang-bang reference from its time zero,
    for `tracking_s` of loop time, recorded."""
    reply = rig.set_gains(gains)
    label = f"tracking: {name} gains Kp={gains.kp:.4g} Ki={gains.ki:.4g} Kd={gains.kd:.4g}"
    started = rig.command("record", action="start", label=label)
    rig.command("arm")
    running = rig.command("start")
    until_cycle = running["cycle"] + round(options.tracking_s / period_s)
    rig.wait_for(lambda s: s["state"] == "RUNNING" and s["cycle"] >= until_cycle, options.tracking_s + RUN_SLACK_S,
                 f"{options.tracking_s:g} s of tracking")
    rig.command("disarm")
    return _stop_recording(rig, started, label, reply)


def _stop_recording(rig: DemoRig, started: dict[str, Any], label: str,
                    gains_reply: dict[str, Any] | None = None) -> Recorded:
    stopped = rig.command("record", action="stop")["run"]
    if stopped["id"] != started["run"]["id"]:
        raise DemoError(f"record stop ended run {stopped['id']}, not the demo's {started['run']['id']}")
    return Recorded(find_run(rig.state_dir, stopped["id"]), label, int(stopped["lost"]), gains_reply)


def identify(run: Run, seed: int, progress: Progress) -> SweepResult:
    """The study's sweep on the recorded run folder (its metadata names input, output and Ts),
    estimated on its first 70 % and validated on the rest."""
    return run_sweep(load(run.path), SweepOptions(seed=seed, split=Split(sample=None, fraction=ESTIMATION_FRACTION)),
                     progress)


def model_to_tune(result: SweepResult) -> tuple[str, SweepRow]:
    """The study tunes on its FPA model; least squares' best stands in when FPA has none."""
    for method in ("fpa", "ls"):
        choice = next(c for c in result.choices if c.method == method)
        if choice.row is not None:
            return method, choice.row
    raise DemoError("identification found no stable model with FPA or least squares to tune on")


def rig_model(run: Run) -> ArxModel:
    """The model the simulated rig ran, as the run's metadata names it (its warnings are in the
    daemon's log already)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        return load_model(run.meta["model"])


def tune(model: ArxModel, name: str, seed: int, folder: Path, period_s: float, progress: Progress) -> Tuning:
    return tune_and_write(folder, model, name, TuneSettings(method="fpa", seed=seed), HEURISTIC_GAINS, STUDY_RUN_S,
                          period_s, progress)
