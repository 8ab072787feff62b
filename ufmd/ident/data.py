"""Input-output records for identification, from the file formats a lab has at hand.

- CSV (`,` `;` or tab) and whitespace text (.dat, .txt, anything else), with or without a header
  row: columns by name or 0-based position (ufmd.ident.tables);
- MATLAB .mat, v4 to v7.3, and NumPy .npz: a matrix variable and its columns, or one vector
  variable per signal (ufmd.ident.containers);
- a run folder of the daemon (`ufmd cmd record`): its data.npz, which names its period, input,
  output and units itself.

What the file says about itself (ufmd.ident.metadata: period, default columns, units, open or
closed loop) fills in what the command line leaves out. Without a choice, a record of exactly
two signal columns is read as (u, y), the DaISy order. The sampling period is `ts_s` if given,
else a time column or vector (`t`, `t_s`, `time`; uniform steps required), else the metadata.
Only the chosen columns are read as numbers, and every error is a DataError that names the
file and the line, column or variable at fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ufmd.arx import ArxModel
from ufmd.ident.containers import read_mat, read_npz
from ufmd.ident.metadata import FREQUENCY_NAMES, PERIOD_NAMES, DataError
from ufmd.ident.tables import Table, read_csv, read_whitespace
from ufmd.run_files import DATA_FILE as RUN_DATA_FILE
from ufmd.telemetry_schema import FIELDS

Column = str | int

TIME_NAMES = ("t", "t_s", "time", "time_s")
#: A time column's steps may deviate from their median by this fraction of it (clock jitter).
TIME_STEP_TOLERANCE = 0.1
DETRENDS = ("none", "mean", "linear")
#: The column of a ufmd recording (`ufmd run --record`) that holds the PID's reference.
REFERENCE_FIELD = "r_rad"


@dataclass(frozen=True)
class Selection:
    """Which signals to read: names or 0-based positions; `variable` is a .mat/.npz matrix;
    the units, when given, override the file's."""

    input: Column | None = None
    output: Column | None = None
    variable: str | None = None
    time: Column | None = None
    input_unit: str | None = None
    output_unit: str | None = None


@dataclass(frozen=True)
class IoRecord:
    u: np.ndarray
    y: np.ndarray
    ts_s: float
    source: str
    input_label: str
    output_label: str
    ts_origin: str
    input_unit: str = ""
    output_unit: str = ""
    loop: str = ""  # "open", "closed", or "" where nothing says
    loop_origin: str = ""
    treatment: str = ""  # what was done to the signals after reading: "mean removed"
    unmeasured: str = ""  # why some outputs are NaN: a ufmd recording's skipped cycles and missed reads

    @property
    def samples(self) -> int:
        return len(self.y)

    @property
    def unmeasured_samples(self) -> int:
        return int(np.count_nonzero(~np.isfinite(self.y)))

    @property
    def input_axis(self) -> str:
        """The input's axis label: its name and unit, as the file gives them."""
        return _axis(self.input_label, self.input_unit)

    @property
    def output_axis(self) -> str:
        return _axis(self.output_label, self.output_unit)


def _axis(label: str, unit: str) -> str:
    return f"{label} [{unit}]" if unit else f"{label} (no unit given)"


def parse_column(text: str) -> Column:
    """A CLI column choice: an integer is a position, anything else a name."""
    text = text.strip()
    return int(text) if text.lstrip("-").isdigit() else text


def load(path: Path | str, selection: Selection = Selection(), ts_s: float | None = None) -> IoRecord:
    path = Path(path)
    if path.is_dir() and (path / RUN_DATA_FILE).is_file():  # a run folder of the daemon (ufmd.recordings)
        path = path / RUN_DATA_FILE
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    suffix = path.suffix.lower()
    named = [c for c in (selection.input, selection.output, selection.time) if isinstance(c, str)]
    if suffix == ".mat":
        table = read_mat(path, selection.variable, named)
    elif suffix == ".npz":
        table = read_npz(path, selection.variable, named)
    elif suffix == ".csv":
        table = read_csv(path)
    else:
        table = read_whitespace(path)
    return _record(path, table, selection, ts_s)


def detrended(record: IoRecord, how: str) -> IoRecord:
    """The record with the mean, or the least-squares line, taken out of u and y (ARX has no
    constant term: an offset in either biases every coefficient)."""
    if how not in DETRENDS:
        raise ValueError(f"detrend '{how}': expected one of {', '.join(DETRENDS)}")
    if how == "none":
        return record
    k = np.arange(record.samples, dtype=float)
    degree = 0 if how == "mean" else 1

    def trend_free(x: np.ndarray) -> np.ndarray:
        """Fitted to the measured samples (NaN: not measured, and stays so)."""
        measured = np.isfinite(x)
        if np.count_nonzero(measured) <= degree:
            return x - np.nanmean(x)
        return x - np.polyval(np.polyfit(k[measured], x[measured], degree), k)

    what = "mean removed" if how == "mean" else "linear trend removed"
    return replace(record, u=trend_free(record.u), y=trend_free(record.y), treatment=what)


# -- choosing signals -----------------------------------------------------------------------------


def _record(path: Path, table: Table, selection: Selection, ts_s: float | None) -> IoRecord:
    meta = table.metadata
    time_index = _time_index(path, table, selection.time)
    signals = [i for i in range(len(table.columns)) if i != time_index]
    wanted_u = selection.input if selection.input is not None else meta.input
    wanted_y = selection.output if selection.output is not None else meta.output
    if wanted_u is None and wanted_y is None:
        if len(signals) != 2:
            raise DataError(
                f"{path}: {len(signals)} signal columns ({_listing(table.labels)}): choose them with "
                "--input and --output"
            )
        i_u, i_y = signals
    else:
        if wanted_u is None or wanted_y is None:
            raise DataError(f"{path}: give both --input and --output (or neither, for a two-column file)")
        i_u = _index(path, table, wanted_u, "input")
        i_y = _index(path, table, wanted_y, "output")
        if i_u == i_y:
            raise DataError(f"{path}: input and output are the same column '{table.labels[i_u]}'")
    u = _finite_values(path, table, i_u)
    if _is_recording(table) and time_index is not None:
        label = table.labels[time_index]
        t = table.columns[time_index].values(path)
        median_s = _median_step(path, t, label)
        if ts_s is None and table.metadata.ts_s is None:
            period, origin = median_s, f"time column '{label}', its median step"
        else:
            period, origin = _period(path, table, None, ts_s)
        u, y, unmeasured = _on_cycle_grid(path, label, t, period, u, table.columns[i_y].values(path))
    else:
        y, unmeasured = _finite_values(path, table, i_y), ""
        period, origin = _period(path, table, time_index, ts_s)
    loop, loop_origin = _loop(path, table)
    return IoRecord(
        u, y, period, str(path), table.labels[i_u], table.labels[i_y], origin,
        input_unit=selection.input_unit if selection.input_unit is not None else _unit(table, i_u),
        output_unit=selection.output_unit if selection.output_unit is not None else _unit(table, i_y),
        loop=loop, loop_origin=loop_origin, unmeasured=unmeasured,
    )


def _is_recording(table: Table) -> bool:
    """A run of ufmd's loop (`ufmd cmd record`, `ufmd run --record`): its telemetry fields, each
    row a cycle on the loop's grid."""
    return {f.name for f in FIELDS} <= {c.name for c in table.columns}


def _on_cycle_grid(
    path: Path, label: str, t: np.ndarray, ts_s: float, u: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray, str]:
    """u and y of a recording at every cycle of its grid (`t`: its time column, checked by
    `_median_step`). A cycle the loop skipped (a late wake, counted as a missed period) has no
    row: its output was not measured (NaN) and its input is the last one written, which the DAC
    held. A cycle without a sample has a row with y NaN."""
    cycles = np.rint((t - t[0]) / ts_s).astype(np.int64)
    off_grid = np.flatnonzero(np.abs(t - t[0] - cycles * ts_s) > TIME_STEP_TOLERANCE * ts_s)
    if off_grid.size:
        raise DataError(f"{path}: time column '{label}' at sample {off_grid[0]} ({t[off_grid[0]]:.6g} s) is off "
                        f"the loop's grid of {ts_s:g} s")
    backwards = np.flatnonzero(np.diff(cycles) < 1)
    if backwards.size:
        raise DataError(f"{path}: time column '{label}' does not increase at sample {backwards[0] + 1}")
    skipped = int(cycles[-1] + 1 - len(cycles))
    without_sample = int(np.count_nonzero(~np.isfinite(y)))
    if skipped == 0 and without_sample == 0:
        return u, y, ""
    held_from = np.searchsorted(cycles, np.arange(cycles[-1] + 1), side="right") - 1
    y_on_grid = np.full(int(cycles[-1]) + 1, np.nan)
    y_on_grid[cycles] = y
    parts = [f"{skipped} cycle(s) the loop skipped, the input held"] * bool(skipped)
    parts += [f"{without_sample} cycle(s) without a sample"] * bool(without_sample)
    return u[held_from], y_on_grid, "; ".join(parts)


def _finite_values(path: Path, table: Table, index: int) -> np.ndarray:
    values = table.columns[index].values(path)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise DataError(
            f"{path}: column '{table.labels[index]}' has {bad.size} non-finite value(s), the first at sample {bad[0]}"
        )
    return values


def _unit(table: Table, index: int) -> str:
    """The file's metadata first, then the header's `name [unit]`, then ufmd's own field names."""
    column = table.columns[index]
    schema = {f.name: f.unit for f in FIELDS}
    return table.metadata.unit_of(column.label, column.name) or column.unit or schema.get(column.name, "")


def _loop(path: Path, table: Table) -> tuple[str, str]:
    """Open or closed, and why it is believed: the file's word, or a ufmd recording's reference."""
    if table.metadata.loop:
        return table.metadata.loop, table.metadata.loop_origin
    if REFERENCE_FIELD in table.labels:
        reference = table.columns[table.labels.index(REFERENCE_FIELD)]
        try:
            running = bool(np.any(np.isfinite(reference.values(path))))
        except DataError:  # not numbers: not a ufmd recording after all
            running = False
        if running:
            return "closed", f"a ufmd recording with a reference ({REFERENCE_FIELD}): the PID closed the loop"
    return "", ""


def _listing(labels: Sequence[str]) -> str:
    return ", ".join(f"{i}: '{label}'" for i, label in enumerate(labels)) or "none"


def _index(path: Path, table: Table, choice: Column, role: str) -> int:
    labels = table.labels
    if isinstance(choice, int):
        if not 0 <= choice < len(labels):
            raise DataError(
                f"{path}: {role} column {choice} does not exist: the file has {len(labels)} column(s), "
                f"positions 0..{len(labels) - 1} ({_listing(labels)})"
            )
        return choice
    if choice in labels:
        return labels.index(choice)
    by_name = [i for i, c in enumerate(table.columns) if c.name == choice]
    if len(by_name) == 1:
        return by_name[0]
    raise DataError(f"{path}: no {role} column named '{choice}'; there are {_listing(labels)}")


def _time_index(path: Path, table: Table, choice: Column | None) -> int | None:
    if choice is not None:
        return _index(path, table, choice, "time")
    named = [i for i, c in enumerate(table.columns) if c.name in TIME_NAMES]
    return named[0] if named else None


def _period(path: Path, table: Table, time_index: int | None, ts_s: float | None) -> tuple[float, str]:
    if ts_s is not None:
        if not (math.isfinite(ts_s) and ts_s > 0):
            raise DataError(f"--ts {ts_s!r}: expected a sampling period > 0 in seconds")
        return float(ts_s), "--ts"
    if time_index is not None:
        label = table.labels[time_index]
        return _period_of_time(path, table.columns[time_index].values(path), label), f"time column '{label}'"
    if table.metadata.ts_s is not None:
        return table.metadata.ts_s, table.metadata.ts_origin
    raise DataError(
        f"{path}: no sampling period: the file has no time column ({', '.join(TIME_NAMES)}) or period "
        f"({', '.join(PERIOD_NAMES + FREQUENCY_NAMES)}); give it with --ts SECONDS"
    )


def _median_step(path: Path, t: np.ndarray, label: str) -> float:
    """The time column's median step: at least two finite samples, increasing."""
    steps = np.diff(t)
    if steps.size == 0 or not np.all(np.isfinite(steps)):
        raise DataError(f"{path}: time column '{label}' has fewer than two finite samples")
    period = float(np.median(steps))
    if not period > 0:
        raise DataError(f"{path}: time column '{label}' does not increase")
    return period


def _period_of_time(path: Path, t: np.ndarray, label: str) -> float:
    period = _median_step(path, t, label)
    steps = np.diff(t)
    worst = float(np.max(np.abs(steps - period)))
    if worst > TIME_STEP_TOLERANCE * period:
        raise DataError(
            f"{path}: time column '{label}' is not uniformly sampled (steps {steps.min():.6g} to "
            f"{steps.max():.6g} s around {period:.6g} s): resample the record, or give --ts to ignore it"
        )
    return period


def simulated_record(
    model: ArxModel,
    u: np.ndarray,
    noise_fraction: float = 0.001,
    seed: int | None = 0,
    source: str = "",
) -> IoRecord:
    """The record a rig with this model would give: the free-run output to `u` plus white
    measurement noise of `noise_fraction` times the output's standard deviation (the default
    is about an encoder's quantisation on the paper's rig; output noise biases an ARX fit, so
    more of it gives models further from the truth, not harder searches)."""
    u = np.asarray(u, dtype=float)
    y = model.simulate(u)
    noise = noise_fraction * float(np.std(y)) * np.random.default_rng(seed).standard_normal(len(y))
    label = source or f"simulated {model.name or 'ARX model'} with {100 * noise_fraction:g} % noise (seed {seed})"
    return IoRecord(u, y + noise, model.ts_s, label, "u", "y", f"model {model.name or ''}".strip(),
                    input_unit="V", output_unit="rad", loop="open", loop_origin="simulated without feedback")
