"""The demo's summary.md and summary.json: the study's three tables from this run, beside what the
study printed, and what differs from it (each difference measured here, not asserted)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ufmd.arx import ArxModel
from ufmd.demo.paper import PUBLISHED_GAINS, PUBLISHED_MODELS, PublishedModel, model_warnings
from ufmd.demo.steps import DemoOptions, Recorded
from ufmd.ident.estimate import METHOD_NAMES
from ufmd.ident.sweep import SweepResult, SweepRow
from ufmd.ident.validation import fit_text
from ufmd.report.analysis import RunAnalysis
from ufmd.tune.report import GainSetRow, markdown_table
from ufmd.tune.session import Tuning


@dataclass(frozen=True)
class DemoResult:
    options: DemoOptions
    rig_model: ArxModel  # what the simulated rig runs
    excitation: Recorded
    sweep: SweepResult
    tuned_on: str  # the method whose model was tuned on
    tuning: Tuning
    tracking: tuple[Recorded, Recorded]  # heuristic, tuned
    recorded: tuple[RunAnalysis, ...]  # the tracking runs, as `ufmd report` reads them
    recorded_rows: list[GainSetRow]
    daemon_exit: int
    folder: Path
    step_seconds: dict[str, float]
    total_s: float

    @property
    def recorded_warnings(self) -> tuple[str, ...]:
        """The report's: gains on a search bound, a saturated output."""
        return tuple(w for analysis in self.recorded for w in analysis.warnings)


def write(folder: Path, result: DemoResult) -> str:
    text = summary_text(result)
    (folder / "summary.md").write_text(text)
    (folder / "summary.json").write_text(json.dumps(_finite(summary_record(result)), indent=2) + "\n")
    return text


def summary_text(r: DemoResult) -> str:
    lines = [
        "# ufmd demo: the study on the simulated rig", "",
        f"The daemon ran the simulated rig (the {r.rig_model.name} model at Ts = {r.rig_model.ts_s:g} s) and was "
        f"driven only over Zenoh; seed {r.options.seed}. It ended with status {r.daemon_exit}.", "",
        "| step | wall (s) |", "|---|---|",
        *[f"| {name} | {seconds:.1f} |" for name, seconds in r.step_seconds.items()],
        f"| **total** | **{r.total_s:.1f}** |", "",
        "## Excitation run", "",
        f"{r.excitation.label}: run `{r.excitation.run.run_id}`, "
        f"{r.excitation.run.meta.get('samples', '?')} samples, {r.excitation.lost} lost "
        f"(rig/state/runs/).", "",
        "## Table 35.1: identification, orders 2-10", "",
        *_table_35_1(r.sweep), "",
        *[f"- best {c.method}: {c.reason}" for c in r.sweep.choices], "",
        "All the criteria, the residual tests and the figures: identify/summary.md, identify/*.png.", "",
        "## Table 35.2: the chosen models and the study's", "",
        *_table_35_2(r.sweep), "",
        f"## Table 35.3 on the model: tuning on the identified {r.tuned_on.upper()} model", "",
        r.tuning.header.split("\n\n", 1)[1], "",
        markdown_table(r.tuning.rows, r.tuning.criterion), "",
        "## Table 35.3 on the rig: the two recorded tracking runs", "",
        "Each gain set was pushed over Zenoh (`gains/set`), then the bang-bang reference ran and was recorded.", "",
        markdown_table(r.recorded_rows, None, first="run"), "",
        *[f"- {run.label}: run `{run.run.run_id}`, {run.lost} samples lost; the daemon predicted: "
          f"{run.gains_reply.get('prediction', '-')}{_warning(run.gains_reply)}" for run in r.tracking if run.gains_reply],
        *[f"- warning: {w}" for w in r.recorded_warnings], "",
        "## Figures", "",
        *_figures(r.folder), "",
        "The daemon's log: rig/daemon.log; its audit log of every request: rig/state/audit.jsonl.", "",
        "## What differs from the study", "",
        *[f"- {d}" for d in differences(r)], "",
    ]
    return "\n".join(lines)


#: What each folder's figures show, by the study's figures where it has them.
FIGURE_FOLDERS = (
    ("identify", "identification: measured and predicted output, one-step error, residual correlations and "
                 "pole-zero map of each method's best model; convergence of the searches; MSE by order"),
    ("tune", "tuning on the model: responses and voltage of each gain set, the objective's convergence "
             "(the study's Fig. 35.10) and the gains' (Fig. 35.11)"),
    ("report", "the recorded runs: hub angle and reference, error, voltage, tip acceleration and its spectrum"),
)


def _figures(folder: Path) -> list[str]:
    lines = []
    for name, what in FIGURE_FOLDERS:
        files = sorted(p.name for p in (folder / name).glob("*.png"))
        lines.append(f"- {name}/ ({what}): {', '.join(files) if files else 'none'}")
    return lines


def _warning(reply: dict[str, Any]) -> str:
    return f" (warning: {reply['warning']})" if reply.get("warning") else ""


def _table_35_1(sweep: SweepResult) -> list[str]:
    methods = sweep.options.methods
    head = "| order | " + " | ".join(f"{m.upper()} modelling MSE | {m.upper()} validation MSE | {m.upper()}" for m in methods)
    rule = "|---|" + "---|---|---|" * len(methods)
    rows = []
    for order in sweep.options.orders:
        cells = []
        for method in methods:
            row = next(x for x in sweep.rows_of(method) if x.order == order)
            v = row.validation
            cells.append(f"{v.modelling_mse:.4e} | {v.validation_mse:.4e} | {v.correlation.verdict}, {v.stability}")
        rows.append(f"| {order} | " + " | ".join(cells) + " |")
    return [head + " |", rule, *rows]


def _table_35_2(sweep: SweepResult) -> list[str]:
    lines = ["| model | a | b | pole magnitudes | modelling MSE | validation MSE |", "|---|---|---|---|---|---|"]
    for choice in sweep.choices:
        if choice.row is None:
            lines.append(f"| {METHOD_NAMES[choice.method]}: none chosen | | | | | |")
            continue
        lines.append(_model_row(f"{METHOD_NAMES[choice.method]} {choice.row.structure.label} (here)",
                                choice.row.estimate.model, choice.row.validation.modelling_mse,
                                choice.row.validation.validation_mse))
    for published in PUBLISHED_MODELS:
        lines.append(_model_row(f"{METHOD_NAMES[published.method]} ARX({published.model.na}), the study "
                                f"(`{published.model.name}`)", published.model, published.modelling_mse,
                                published.validation_mse))
    return lines


def _model_row(name: str, model: ArxModel, modelling_mse: float, validation_mse: float) -> str:
    a = ", ".join(f"{x:.4g}" for x in model.a)
    b = ", ".join(f"{x:.4g}" for x in model.b)
    verdict = "" if model.is_stable() else " **UNSTABLE**"
    poles = ", ".join(f"{abs(p):.4f}" for p in model.poles())
    return f"| {name} | {a} | {b} | {poles}{verdict} | {modelling_mse:.4e} | {validation_mse:.4e} |"


def differences(r: DemoResult) -> list[str]:
    """What this run shows that the study does not, or shows otherwise."""
    found = [_csa3(published) for published in PUBLISHED_MODELS if not published.model.is_stable()]
    found += _identified_back(r)
    found.append(_mse_scale(r.sweep))
    found += _criterion(r.sweep)
    found.append(_gains(r))
    found.append("The study gives its bang-bang reference only as ±0.3 rad over 21 s and no sampling period: the "
                 "waveform here (0 until 1 s, +0.3 rad until 8 s, -0.3 rad until 15 s, 0 until 21 s) and Ts = 0.01 s "
                 "are ufmd's documented choices.")
    return found


def _csa3(published: PublishedModel) -> str:
    said = "; ".join(model_warnings(published.model)) or published.model.stability_text()
    return (f"The study's {METHOD_NAMES[published.method]} ARX({published.model.na}) as printed is unstable, "
            f"although the study calls it stable: {said}. Four printed digits are not enough for a near-integrator.")


def _identified_back(r: DemoResult) -> list[str]:
    """How far each method's ARX model of the rig's own order lands from the rig's model
    (methods that found the same model share a line)."""
    truth = r.rig_model
    found: dict[str, list[str]] = {}
    for method in r.sweep.options.methods:
        row = next((x for x in r.sweep.rows_of(method) if x.order == truth.na), None)
        if row is None:
            continue
        model = row.estimate.model
        text = (f"a within {_relative(model.a, truth.a):.2%}, b within {_relative(model.b, truth.b):.2%} (the largest "
                f"relative difference), free-run fit {fit_text(row.validation.free_run_fit_percent)} % on validation")
        found.setdefault(text, []).append(METHOD_NAMES[method])
    return [f"{_listing(names)}: ARX({truth.na}) identified back the rig's {truth.name}: {text}."
            for text, names in found.items()]


def _listing(names: list[str]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _relative(found: tuple[float, ...], truth: tuple[float, ...]) -> float:
    return float(np.max(np.abs(np.subtract(found, truth)) / np.abs(truth)))


def _mse_scale(sweep: SweepResult) -> str:
    fpa2 = next((x for x in sweep.rows_of("fpa") if x.order == 2), None)
    here = f"{fpa2.validation.modelling_mse:.3e}" if fpa2 else "-"
    published = PUBLISHED_MODELS[0]
    return (f"MSEs are far smaller here (FPA ARX(2) modelling MSE {here} rad² against the study's "
            f"{published.modelling_mse:.5e}): the simulated rig's only noise is the encoder's quantisation, and "
            "its excitation is a PRBS chosen for identification; the study measured the real rig.")


def _criterion(sweep: SweepResult) -> list[str]:
    """Where the study's criterion (lowest one-step validation MSE) picks another order."""
    lines = []
    for choice in sweep.choices:
        rows = sweep.rows_of(choice.method)
        study = min(rows, key=lambda x: (x.validation.validation_mse, x.order))
        if choice.row is not None and study is not choice.row:
            lines.append(f"{METHOD_NAMES[choice.method]}: the study's criterion, the lowest one-step validation MSE, "
                         f"picks {_label(study)}; ufmd picks {_label(choice.row)} on its free-run fit, stability and "
                         "residual tests.")
    return lines


def _label(row: SweepRow) -> str:
    return (f"{row.structure.label} ({row.validation.stability}, free-run fit "
            f"{fit_text(row.validation.free_run_fit_percent)} %)")


def _gains(r: DemoResult) -> str:
    tuned = r.tuning.result.gains
    paper = PUBLISHED_GAINS["FPA"]
    heuristic, tuned_run = (analysis.summary.max_overshoot_percent for analysis in r.recorded)
    return (f"FPA tuned Kp = {tuned.kp:.4g}, Ki = {tuned.ki:.4g}, Kd = {tuned.kd:.4g} here, against the study's "
            f"Kp = {paper.kp:g}, Ki = {paper.ki:g}, Kd = {paper.kd:g}; on the recorded runs the largest overshoot "
            f"went from {heuristic:.2f} % (heuristic) to {tuned_run:.2f} % (tuned), "
            f"{r.recorded_rows[1].overshoot_improvement_percent:+.1f} %.")


def summary_record(r: DemoResult) -> dict[str, Any]:
    return {
        "options": asdict(r.options),
        "warnings": list(r.recorded_warnings),
        "rig_model": r.rig_model.name,
        "excitation_run": r.excitation.run.run_id,
        "tracking_runs": [run.run.run_id for run in r.tracking],
        "chosen": {c.method: (c.row.structure.label if c.row else None) for c in r.sweep.choices},
        "tuned_on": r.tuned_on,
        "tuned_gains": asdict(r.tuning.result.gains),
        "simulated_rows": [asdict(x) for x in r.tuning.rows],
        "recorded_rows": [asdict(x) for x in r.recorded_rows],
        "differences": differences(r),
        "daemon_exit": r.daemon_exit,
        "step_seconds": r.step_seconds,
        "total_s": r.total_s,
    }


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: null stands for them (a diverging fit, a missing pulse)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value
