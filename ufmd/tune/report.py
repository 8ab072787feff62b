"""The study's Table 35.3 for a set of gain sets: overshoot and steady-state error of the
positive and the negative pulse, MSE, the objective, and the improvement over the baseline.
`ufmd tune` makes it from simulated runs, `ufmd report` from recorded ones (which have no
objective)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ufmd import metrics
from ufmd.pid import PidGains
from ufmd.tune.closed_loop import ClosedLoopRun, Rig, Scenario, simulate
from ufmd.tune.objective import Objective
from ufmd.tune.tuner import TuneResult


@dataclass(frozen=True)
class PulseMetrics:
    overshoot_percent: float
    steady_state_error_rad: float


@dataclass(frozen=True)
class GainSetRow:
    name: str
    gains: PidGains
    objective: float | None  # None: a recorded run, scored by no tuning criterion
    mse_rad2: float
    positive: PulseMetrics | None
    negative: PulseMetrics | None
    mse_improvement_percent: float  # over the baseline (row 0); 0 for the baseline itself
    overshoot_improvement_percent: float


def _pulse(summary: metrics.TrackingSummary, sign: float) -> PulseMetrics | None:
    for m in summary.segments:
        if m.segment.target_rad * sign > 0 and m.overshoot_percent is not None:
            return PulseMetrics(m.overshoot_percent, m.steady_state_error_rad)
    return None


def _improvement(baseline: float, value: float) -> float:
    return 100.0 * (baseline - value) / baseline if baseline else 0.0


def gain_set_rows(
    named: list[tuple[str, PidGains, metrics.TrackingSummary]], objectives: list[float | None]
) -> list[GainSetRow]:
    """A row for each (name, gains, summary), the first being the baseline."""
    base = named[0][2]
    return [
        GainSetRow(
            name, gains, objective, s.mse_rad2, _pulse(s, +1.0), _pulse(s, -1.0),
            _improvement(base.mse_rad2, s.mse_rad2),
            _improvement(base.max_overshoot_percent, s.max_overshoot_percent),
        )
        for (name, gains, s), objective in zip(named, objectives)
    ]


def compare(
    rig: Rig, scenario: Scenario, objective: Objective, gain_sets: dict[str, PidGains]
) -> tuple[list[GainSetRow], ClosedLoopRun]:
    """Rows for each named gain set, the first being the baseline, and their runs."""
    population = np.array([[g.kp, g.ki, g.kd] for g in gain_sets.values()])
    run = simulate(rig, scenario, population)
    segments = scenario.reference.segments(scenario.duration_s)
    costs = objective(run, segments, (scenario.pid.output_min_volts, scenario.pid.output_max_volts))
    summaries = [metrics.tracking_summary(run.t_s, run.r_rad, y, segments) for y in run.y_rad]
    named = [(name, gains, s) for (name, gains), s in zip(gain_sets.items(), summaries)]
    return gain_set_rows(named, [float(c) for c in costs]), run


def markdown_table(rows: list[GainSetRow], criterion: str | None, first: str = "gains") -> str:
    """The table; without a `criterion`, no objective column (recorded runs)."""
    scored = criterion is not None
    lines = [
        f"| {first} | Kp | Ki | Kd | overshoot + pulse (%) | ss error + pulse (rad) | overshoot − pulse (%) "
        f"| ss error − pulse (rad) | MSE (rad²) |{f' {criterion} |' if scored else ''} MSE improvement (%) "
        "| overshoot improvement (%) |",
        "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if scored else ""),
    ]
    for r in rows:
        def pulse(p: PulseMetrics | None) -> str:
            return "- | -" if p is None else f"{p.overshoot_percent:.2f} | {p.steady_state_error_rad:.2e}"
        objective = f" {r.objective:.4e} |" if scored and r.objective is not None else " - |" if scored else ""
        lines.append(
            f"| {r.name} | {r.gains.kp:.4g} | {r.gains.ki:.4g} | {r.gains.kd:.4g} | {pulse(r.positive)} | "
            f"{pulse(r.negative)} | {r.mse_rad2:.4e} |{objective} {r.mse_improvement_percent:+.1f} | "
            f"{r.overshoot_improvement_percent:+.1f} |"
        )
    return "\n".join(lines)


def write_gains_file(path: Path, gains: PidGains, comment: str) -> None:
    """A [gains] table: `ufmd gains set --from FILE` and `ufmd run --gains FILE` read it."""
    path.write_text(f"# {comment}\n[gains]\nkp = {gains.kp!r}\nki = {gains.ki!r}\nkd = {gains.kd!r}\n")


def write_summary(out: Path, result: TuneResult, rows: list[GainSetRow], header: str, criterion: str) -> None:
    (out / "summary.md").write_text(f"{header}\n\n{markdown_table(rows, criterion)}\n")
    record = {
        "method": result.method,
        "seed": result.seed,
        "evaluations": result.evaluations,
        "best_cost": result.cost,
        "gains": asdict(result.gains),
        "rows": [asdict(r) for r in rows],
        "best_cost_per_generation": result.best_cost_per_generation.tolist(),
        "best_gains_per_generation": result.best_gains_per_generation.tolist(),
    }
    (out / "summary.json").write_text(json.dumps(record, indent=2) + "\n")
