"""`ufmd runs list|show|export`: the recorded runs of a state directory, read offline (no
daemon needed), and a run as CSV or as a MATLAB file (`load run.mat` in MATLAB)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import numpy as np

from ufmd.config import DaemonConfig
from ufmd.run_files import INPUT_FIELD, OUTPUT_FIELD, Run, find_run, list_runs, units_text
from ufmd.store import write_recording
from ufmd.telemetry_schema import FIELDS

EXIT_OK = 0
EXIT_USAGE = 2


def state_dir_option(parser: argparse.ArgumentParser) -> None:
    default = DaemonConfig().state_dir
    parser.add_argument("--state-dir", type=Path, default=Path(default), metavar="DIR",
                        help=f"the daemon's state directory, whose runs/ holds the runs (default {default})")


def register(sub: argparse._SubParsersAction) -> None:
    runs = sub.add_parser("runs", description=(
        "The runs recorded with `ufmd cmd record start|stop`, kept in the state directory's runs/ folder: "
        "list them, show one's metadata, export one as CSV or as a MATLAB file."))
    runs_sub = runs.add_subparsers(dest="runs_command", required=True, metavar="list|show|export")
    listing = runs_sub.add_parser("list", help="every run, oldest first (incomplete ones marked)")
    state_dir_option(listing)
    listing.set_defaults(handler=_list)
    show = runs_sub.add_parser("show", help="what a run was: gains, model, reference, how it ended, ...")
    show.add_argument("run", help="its id, the start of its id, or its folder")
    state_dir_option(show)
    show.set_defaults(handler=_show)
    export = runs_sub.add_parser("export", help="a run as CSV (ufmd identify reads it) or MATLAB .mat (v5)")
    export.add_argument("run", help="its id, the start of its id, or its folder")
    form = export.add_mutually_exclusive_group(required=True)
    form.add_argument("--csv", type=Path, metavar="FILE", help="write CSV, with the metadata as # lines")
    form.add_argument("--mat", type=Path, metavar="FILE", help="write a MATLAB v5 file: a column vector per "
                      "signal, ts_s, input, output, units and a struct meta")
    state_dir_option(export)
    export.set_defaults(handler=_export)


def _list(args: argparse.Namespace) -> int:
    runs = list_runs(args.state_dir)
    if not runs:
        print(f"no runs in {args.state_dir}/runs (ufmd cmd record start records one; --state-dir names another)")
        return EXIT_OK
    for run in runs:
        print(_line(run))
    return EXIT_OK


def _line(run: Run) -> str:
    meta = run.meta
    label = f"  {meta['label']}" if meta.get("label") else ""
    if not run.complete:
        return (f"{run.run_id}  started {meta.get('started_utc', '?')}  INCOMPLETE ({meta.get('end', '?')}: being "
                f"recorded, or its daemon ended before it was written){label}")
    duration_s = meta["samples"] * meta["ts_s"]
    lost = f", {meta['lost']} LOST" if meta["lost"] else ""
    return (f"{run.run_id}  started {meta['started_utc']}  {duration_s:8.2f} s  {meta['samples']} samples{lost}  "
            f"{meta['reference']}  Kp={meta['gains']['kp']:g} Ki={meta['gains']['ki']:g} Kd={meta['gains']['kd']:g}"
            f"{label}")


def _show(args: argparse.Namespace) -> int:
    run = find_run(args.state_dir, args.run)
    for key, value in describe(run):
        print(f"{key + ':':<16}{value}")
    return EXIT_OK


def describe(run: Run) -> list[tuple[str, str]]:
    """The run's metadata as lines of `ufmd runs show`."""
    meta = run.meta
    gains = meta.get("gains", {})
    lines = [("run", f"{run.run_id}{'' if run.complete else ' (INCOMPLETE)'}"), ("folder", str(run.path)),
             ("label", meta.get("label") or "-"), ("requester", meta.get("requester") or "?"),
             ("started", meta.get("started_utc", "?")), ("ended", meta.get("ended_utc", "-")),
             ("how it ended", meta.get("end", "?"))]
    if run.complete:
        lost = f"{meta['lost']} LOST (the telemetry ring was overwritten before a drain)" if meta["lost"] else "0 lost"
        lines += [("samples", f"{meta['samples']} at Ts = {meta['ts_s']:g} s ({meta['samples'] * meta['ts_s']:.2f} s), "
                   f"{lost}"), ("faults", str(meta.get("faults", 0)))]
    lines += [
        ("rig", f"{meta.get('rig', '?')} ({meta.get('rig_id', '?')})"),
        ("model", meta.get("model") or "-"),
        ("gains", f"Kp={gains.get('kp')} Ki={gains.get('ki')} Kd={gains.get('kd')} (revision "
                  f"{meta.get('gains_revision')})"),
        ("reference", meta.get("reference", "?")),
        ("configuration", f"{meta.get('config_source', '?')}, sha256 {meta.get('config_sha256', '?')}"),
        ("ufmd", meta.get("ufmd_version", "?")),
        ("columns", f"input {meta.get('input')}, output {meta.get('output')}, time {meta.get('time')}; "
                    f"{units_text()}"),
    ]
    for key, value in meta.get("at_end", {}).items():
        lines.append((f"at end: {key}", str(value)))
    return lines


def _export(args: argparse.Namespace) -> int:
    run = find_run(args.state_dir, args.run)
    columns = run.columns()
    if args.csv is not None:
        rows = write_recording(args.csv, columns, f"run {run.run_id}", csv_metadata(run))
        print(f"{args.csv}: {rows} samples of run {run.run_id} (ufmd identify {args.csv} reads it)")
    else:
        write_mat(args.mat, run, columns)
        print(f"{args.mat}: {len(columns['t_s'])} samples of run {run.run_id} (MATLAB: load('{args.mat}'))")
    return EXIT_OK


def csv_metadata(run: Run) -> dict[str, str]:
    """The `# key = value` lines of an exported CSV: what ufmd.ident.metadata reads, then notes."""
    meta = run.meta
    gains = meta["gains"]
    return {"ts_s": repr(meta["ts_s"]), "input": INPUT_FIELD, "output": OUTPUT_FIELD, "units": units_text(),
            "run": run.run_id, "started": meta["started_utc"], "gains": f"Kp={gains['kp']} Ki={gains['ki']} "
            f"Kd={gains['kd']}", "model": meta.get("model") or "-", "reference": meta["reference"],
            "end": " ".join(str(meta["end"]).split())}


def write_mat(path: Path, run: Run, columns: dict[str, np.ndarray]) -> None:
    """A MATLAB v5 file (scipy.io.savemat), written whole or not at all."""
    import scipy.io  # here: only an export pays for it

    meta = run.meta
    facts = {k: v for k, v in meta.items() if isinstance(v, (str, int, float)) and not isinstance(v, bool)}
    variables: dict[str, Any] = {f.name: np.asarray(columns[f.name], dtype=float) for f in FIELDS}
    variables.update(ts_s=float(meta["ts_s"]), input=INPUT_FIELD, output=OUTPUT_FIELD, units=units_text(),
                     meta={**facts, "gains": meta["gains"]})
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        scipy.io.savemat(tmp, variables, oned_as="column", do_compression=True)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise

