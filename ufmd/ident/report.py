"""The sweep's tables: in the terminal, and as summary.md, summary.csv and summary.json, with the
best model of each method as a model file (ufmd.arx format) beside them.

The first columns are the study's Table 35.1 (modelling MSE, validation MSE, correlation
verdict, stability); the rest are the fits, criteria and references that make a choice
defensible. JSON numbers that are not finite (a diverging simulation, ln 0) are null.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ufmd.ident.estimate import METHOD_NAMES
from ufmd.ident.sweep import Choice, SweepResult, SweepRow
from ufmd.ident.validation import fit_text

@dataclass(frozen=True)
class WrittenReport:
    summary_md: Path
    summary_csv: Path
    summary_json: Path
    models: dict[str, Path]


def row_fields(row: SweepRow) -> dict[str, Any]:
    """One flat record per (method, order): the CSV row, and the core of a JSON row."""
    v, e = row.validation, row.estimate
    return {
        "method": row.method,
        "order": row.order,
        "na": row.structure.na,
        "nb": row.structure.nb,
        "nk": row.structure.nk,
        "modelling_mse": v.modelling_mse,
        "validation_mse": v.validation_mse,
        "correlation": v.correlation.verdict,
        "stability": v.stability,
        "max_pole_magnitude": v.max_pole_magnitude,
        "one_step_fit_percent": v.one_step_fit_percent,
        "free_run_fit_percent": v.free_run_fit_percent,
        "modelling_one_step_fit_percent": v.modelling_one_step_fit_percent,
        "modelling_free_run_fit_percent": v.modelling_free_run_fit_percent,
        "aic": v.aic,
        "fpe": v.fpe,
        "mdl": v.mdl,
        "least_squares_mse": e.least_squares_mse,
        "excess_over_least_squares": e.excess_over_least_squares,
        "least_squares_in_box": e.least_squares_in_box,
        "box_optimum_mse": e.box_optimum_mse,
        "autocorrelation_statistic": v.correlation.auto_statistic,
        "autocorrelation_threshold": v.correlation.auto_threshold,
        "autocorrelation_lags_outside": v.correlation.auto_outside,
        "crosscorrelation_statistic": v.correlation.cross_statistic,
        "crosscorrelation_threshold": v.correlation.cross_threshold,
        "crosscorrelation_lags_outside": v.correlation.cross_outside,
        "evaluations": e.evaluations,
        "seed": row.seed,
        "elapsed_s": row.elapsed_s,
        "notes": " | ".join(row.notes),
    }


def _method_header(result: SweepResult, method: str) -> str:
    options = result.options.estimation
    if method == "csa":
        c = options.cuckoo
        settings = f"N={c.population}, G={c.generations}, alpha={c.alpha:g}, pa={c.pa:g}, abandon={c.abandon}"
    elif method == "fpa":
        f = options.flower
        settings = f"N={f.population}, G={f.generations}, alpha={f.alpha:g}, p={f.p:g} (p is {f.p_is}), local from {f.local_from}"
    else:
        return f"{METHOD_NAMES[method]} (ls): exact minimiser of the one-step MSE"
    return f"{METHOD_NAMES[method]} ({method}): {settings}; box {options.bounds.describe()}"


TABLE_COLUMNS = (
    "order", "modelling MSE", "validation MSE", "residuals", "stability", "max pole radius",
    "one-step fit %", "free-run fit %", "AIC", "FPE", "MDL", "MSE / LS",
)


def _table_cells(row: SweepRow) -> list[str]:
    v, e = row.validation, row.estimate
    return [
        str(row.order), f"{v.modelling_mse:.4e}", f"{v.validation_mse:.4e}", v.correlation.verdict, v.stability,
        f"{v.max_pole_magnitude:.4f}", fit_text(v.one_step_fit_percent), fit_text(v.free_run_fit_percent),
        f"{v.aic:.3f}", f"{v.fpe:.4e}", f"{v.mdl:.3f}", f"{1.0 + e.excess_over_least_squares:.4f}",
    ]


def _choice_text(choice: Choice) -> str:
    return f"best {choice.method}: {choice.reason}"


def terminal_text(result: SweepResult) -> str:
    lines = [_data_line(result), ""]
    for method in result.options.methods:
        rows = result.rows_of(method)
        cells = [list(TABLE_COLUMNS)] + [_table_cells(r) for r in rows]
        widths = [max(len(c[i]) for c in cells) for i in range(len(TABLE_COLUMNS))]
        lines.append(_method_header(result, method))
        lines += ["  ".join(c.rjust(w) for c, w in zip(line, widths)) for line in cells]
        lines += [f"  ARX({r.order}): {note}" for r in rows for note in r.notes]
        lines.append("")
    lines += [f"WARNING: {w}" for w in result.warnings] + ([""] if result.warnings else [])
    lines += [_choice_text(c) for c in result.choices]
    return "\n".join(lines)


def _data_line(result: SweepResult) -> str:
    r, phases = result.record, result.phases
    treated = f", {r.treatment}" if r.treatment else ""
    if r.unmeasured:
        treated += f", {r.unmeasured_samples} without a measured output ({r.unmeasured}) and left out of every score"
    split = f" ({result.options.split.describe()})" if phases.validation is None else ""
    return (
        f"{r.source}: {r.samples} samples, u = {r.input_axis}, y = {r.output_axis}, Ts = {r.ts_s:g} s "
        f"({r.ts_origin}){treated}; {phases.describe()}{split}; residual tests on the validation phase, "
        f"{result.options.correlation.lags} lags at {100 * result.options.correlation.level:g} %"
    )


def markdown(result: SweepResult) -> str:
    lines = ["# Identification summary", "", _data_line(result), ""]
    for method in result.options.methods:
        rows = result.rows_of(method)
        lines += [f"## {_method_header(result, method)}", ""]
        lines.append("| " + " | ".join(TABLE_COLUMNS) + " |")
        lines.append("|" + "---|" * len(TABLE_COLUMNS))
        lines += ["| " + " | ".join(_table_cells(r)) + " |" for r in rows]
        notes = [f"- ARX({r.order}): {note}" for r in rows for note in r.notes]
        lines += ([""] + notes if notes else []) + [""]
    if result.warnings:
        lines += ["## Warnings", ""] + [f"- {w}" for w in result.warnings] + [""]
    lines += ["## Best models", ""] + [f"- {_choice_text(c)}" for c in result.choices] + [""]
    return "\n".join(lines)


def csv_text(result: SweepResult) -> str:
    buffer = io.StringIO()
    records = [row_fields(r) for r in result.rows]
    writer = csv.DictWriter(buffer, fieldnames=list(records[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    return buffer.getvalue()


def json_document(result: SweepResult) -> dict[str, Any]:
    r, o, v, f = result.record, result.options, result.phases.validation, result.feedback
    rows = []
    for row in result.rows:
        fields = row_fields(row)
        fields["notes"] = list(row.notes)
        fields["a"] = list(row.estimate.model.a)
        fields["b"] = list(row.estimate.model.b)
        fields["poles"] = [[p.real, p.imag] for p in row.validation.poles]
        rows.append(fields)
    return _finite({
        "data": {"source": r.source, "samples": r.samples, "input": r.input_label, "output": r.output_label,
                 "input_unit": r.input_unit, "output_unit": r.output_unit, "ts_s": r.ts_s, "ts_origin": r.ts_origin,
                 "treatment": r.treatment, "unmeasured": r.unmeasured_samples, "unmeasured_why": r.unmeasured,
                 "loop": r.loop, "loop_origin": r.loop_origin, "split": result.split,
                 "validation": None if v is None else {"source": v.source, "samples": v.samples}},
        "feedback_test": None if f is None else {"statistic": f.statistic, "threshold": f.threshold, "lags": f.lags,
                                                 "bartlett_factor": f.bartlett_factor, "feedback": f.feedback},
        "warnings": list(result.warnings),
        "options": {"orders": list(o.orders), "methods": list(o.methods), "nk": o.nk, "seed": o.seed,
                    "allow_unstable": o.allow_unstable, "near_unit_radius": o.near_unit_radius,
                    "parsimony_percent": o.parsimony_percent,
                    "bounds": o.estimation.bounds.describe(), "correlation_lags": o.correlation.lags,
                    "correlation_level": o.correlation.level, "cuckoo": asdict(o.estimation.cuckoo),
                    "flower": asdict(o.estimation.flower)},
        "rows": rows,
        "best": [{"method": c.method, "order": c.row.order if c.row else None, "reason": c.reason} for c in result.choices],
    })


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def write(result: SweepResult, out: Path) -> WrittenReport:
    out.mkdir(parents=True, exist_ok=True)
    md, csv_path, json_path = out / "summary.md", out / "summary.csv", out / "summary.json"
    md.write_text(markdown(result))
    csv_path.write_text(csv_text(result))
    json_path.write_text(json.dumps(json_document(result), indent=2) + "\n")
    models = {}
    for choice in result.choices:
        if choice.row is not None:
            path = out / f"best_{choice.method}.toml"
            choice.row.estimate.model.save(path)
            models[choice.method] = path
    return WrittenReport(md, csv_path, json_path, models)
