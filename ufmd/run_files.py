"""Run folders: their layout and reading them, for `ufmd runs`, `ufmd report` and `ufmd
identify` (the daemon writes them: ufmd.recordings). Nothing of the daemon is imported here.

A run is the folder `<state_dir>/runs/<id>/`, `<id>` = `YYYYmmdd-HHMMSS-xxxxxx` (UTC, then
random):

    data.npz    one vector per telemetry field (ufmd.telemetry_schema), and the metadata
                `ufmd identify` reads: ts_s, input, output, units
    meta.json   what the run was: gains, model, configuration digest, reference, ufmd's
                version, start, end and how it ended, Ts, the input and output columns

While it records, and after a crash, the folder is `.<id>.partial` (its meta.json says when
it started, and "recording" as its end): it is renamed to `<id>` only once both files are
whole on disk, so that a folder that looks complete is complete.
"""

from __future__ import annotations

import json
import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ufmd.telemetry_schema import FIELDS

log = logging.getLogger("ufmd.runs")

RUNS_DIR = "runs"
DATA_FILE = "data.npz"
META_FILE = "meta.json"
PARTIAL_SUFFIX = ".partial"
RUN_SCHEMA = 1
INPUT_FIELD = "u_volts"  # what identification takes as the input of a run, and its output
OUTPUT_FIELD = "y_rad"


class RunError(ValueError):
    """A run that cannot be found or read; the text says which and why."""


def units_text() -> str:
    """`name=unit` of every field that has a unit, as ufmd.ident.metadata reads `units`."""
    return ", ".join(f"{f.name}={f.unit}" for f in FIELDS if f.unit)


def column_facts() -> dict[str, Any]:
    """Which column is what: written into every run's metadata."""
    return {"time": "t_s", "input": INPUT_FIELD, "output": OUTPUT_FIELD, "reference": "r_rad",
            "columns": [{"name": f.name, "unit": f.unit, "doc": f.doc} for f in FIELDS]}


@dataclass(frozen=True)
class Run:
    path: Path
    meta: dict[str, Any]

    @property
    def complete(self) -> bool:
        return not self.path.name.endswith(PARTIAL_SUFFIX)

    @property
    def run_id(self) -> str:
        return str(self.meta.get("id") or self.path.name.strip(".").removesuffix(PARTIAL_SUFFIX))

    @property
    def data_path(self) -> Path:
        return self.path / DATA_FILE

    def columns(self) -> dict[str, np.ndarray]:
        """The run's columns by field name."""
        if not self.complete:
            raise RunError(f"{self.path}: an incomplete run ({self.meta.get('end', '?')}): its data were never "
                           "written")
        try:
            with np.load(self.data_path, allow_pickle=False) as archive:
                columns = {f.name: archive[f.name] for f in FIELDS if f.name in archive.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise RunError(f"{self.data_path}: unreadable ({type(exc).__name__}: {exc})") from None
        missing = [f.name for f in FIELDS if f.name not in columns]
        if missing:
            raise RunError(f"{self.data_path}: no column(s) {', '.join(missing)}: not a run of this ufmd")
        return columns


def read_run(path: Path) -> Run:
    meta_path = path / META_FILE
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise RunError(f"{path}: not a run folder (no {META_FILE})") from None
    except (OSError, ValueError) as exc:
        raise RunError(f"{meta_path}: unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("v") != RUN_SCHEMA:
        raise RunError(f"{meta_path}: not a run record of schema {RUN_SCHEMA}")
    return Run(path, meta)


def list_runs(state_dir: Path) -> list[Run]:
    """Every run in the state directory, oldest first, complete or not (an unreadable folder is
    skipped with a warning)."""
    runs_dir = Path(state_dir) / RUNS_DIR
    if not runs_dir.is_dir():
        return []
    runs = []
    for path in sorted(runs_dir.iterdir(), key=lambda p: p.name.lstrip(".")):
        if not path.is_dir():
            continue
        try:
            runs.append(read_run(path))
        except RunError as exc:
            log.warning("%s", exc)
    return runs


def find_run(state_dir: Path, name: str) -> Run:
    """A run by its folder (a path), its id, or the start of its id."""
    given = Path(name)
    if given.is_dir():
        return read_run(given)
    runs = [run for run in list_runs(state_dir) if run.complete]
    exact = [run for run in runs if run.run_id == name]
    matches = exact or [run for run in runs if run.run_id.startswith(name)]
    if len(matches) == 1:
        return matches[0]
    where = Path(state_dir) / RUNS_DIR
    if not matches:
        raise RunError(f"no run '{name}' in {where} (ufmd runs list shows them; a run folder's path works too)")
    raise RunError(f"'{name}' names {len(matches)} runs in {where}: {', '.join(r.run_id for r in matches[:5])}")
