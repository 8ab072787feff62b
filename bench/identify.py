"""Benchmark of `ufmd identify` as a user runs it (prints numbers; not a test).

The whole command from the shell, on the simulated rig's records (the paper's FPA ARX(2) model
driven by a seeded PRBS, encoder-like noise) of 1,000 and 131,072 samples written as CSV:
orders 2-10, LS + CSA + FPA, with and without figures. Wall time, CPU time (user + system, the
figure workers included) and peak memory of each command, then what the parts cost: the imports
(`import ufmd.ident.command`), the rest of the command without figures (reading and the sweep),
and the figures (the difference the figures make).

`--before DIR` times another source tree of ufmd too (an earlier commit: `git archive COMMIT |
tar -x -C DIR`), in the same run and alternating with this one, so that both see the same load
on a shared machine; the load average is printed before and after.

    nice -n 19 .venv/bin/python bench/identify.py [--before DIR] [--repeats 3] [--no-large]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ufmd.arx import PRESETS
from ufmd.ident.data import simulated_record
from ufmd.reference import prbs

HERE = Path(__file__).resolve().parents[1]
SIZES = (1_000, 131_072)


@dataclass(frozen=True)
class Tree:
    """A ufmd source tree, and how its identify command is asked for figures."""

    name: str
    root: Path
    figures_by_default: bool  # before --figures existed, --out wrote them unless --no-figures

    @classmethod
    def of(cls, name: str, root: Path) -> Tree:
        help_text = _run(root, ["identify", "--help"]).stdout
        return cls(name, root, "--no-figures" in help_text)

    def arguments(self, data: Path, out: Path, figures: bool) -> list[str]:
        flags = ([] if figures else ["--no-figures"]) if self.figures_by_default else (["--figures"] if figures else [])
        return ["identify", str(data), "--input", "u_volts", "--output", "y_rad", "--out", str(out), "--no-progress",
                *flags]


@dataclass(frozen=True)
class Measured:
    wall_s: float
    cpu_s: float
    peak_mib: float


#: What `python -m ufmd` does, from the tree in $UFMD_TREE: an editable install's import hook
#: would otherwise load the installed tree whatever the path says.
PRELUDE = (
    "import os, sys; sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in type(f).__module__]; "
    "sys.path.insert(0, os.environ['UFMD_TREE']); "
)
UFMD = PRELUDE + "from ufmd.cli import main; sys.exit(main(sys.argv[1:]))"
IMPORTS = PRELUDE + "import ufmd.ident.command"


def _environment(root: Path) -> dict[str, str]:
    return {**os.environ, "UFMD_TREE": str(root), "MPLBACKEND": "Agg"}


def _run(root: Path, arguments: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", UFMD, *arguments], env=_environment(root), capture_output=True,
                          text=True, check=False)


def measure(root: Path, command: list[str]) -> Measured:
    """One child process, waited for with its resource usage (its own waited children included)."""
    with tempfile.TemporaryFile() as errors:
        started = time.perf_counter()
        child = subprocess.Popen(command, env=_environment(root), stdout=subprocess.DEVNULL, stderr=errors)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - started
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode != 0:
            errors.seek(0)
            raise SystemExit(f"{' '.join(command)} failed ({child.returncode}): {errors.read().decode()}")
    return Measured(wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024)


def write_record(samples: int, path: Path) -> None:
    record = simulated_record(PRESETS["paper-fpa2"], prbs(samples, 1.0, 10, seed=0), seed=0)
    t = np.arange(samples) * record.ts_s
    np.savetxt(path, np.column_stack([t, record.u, record.y]), delimiter=",", header="t_s,u_volts,y_rad",
               comments="", fmt="%.9g")


def median(values: list[Measured]) -> Measured:
    return Measured(*(statistics.median(getattr(v, f) for v in values) for f in ("wall_s", "cpu_s", "peak_mib")))


def bench_size(trees: list[Tree], samples: int, repeats: int, folder: Path) -> None:
    data = folder / f"rig_{samples}.csv"
    write_record(samples, data)
    runs: dict[tuple[str, str], list[Measured]] = {}
    for _ in range(repeats):
        for tree in trees:
            python = [sys.executable, "-c", UFMD]
            imports = [sys.executable, "-c", IMPORTS]
            runs.setdefault((tree.name, "imports"), []).append(measure(tree.root, imports))
            for figures in (False, True):
                out = folder / f"out_{tree.name}_{samples}_{figures}"
                command = python + tree.arguments(data, out, figures)
                runs.setdefault((tree.name, "figures" if figures else "plain"), []).append(measure(tree.root, command))
    print(f"\n== {samples:,} samples, orders 2-10, LS + CSA + FPA; median of {repeats} "
          f"(wall s / CPU s / peak MiB)")
    print(f"{'tree':<8} {'with figures':>24} {'without':>24} {'imports':>9} {'read+sweep':>11} {'figures':>9}")
    for tree in trees:
        with_figures, plain, imports = (median(runs[tree.name, k]) for k in ("figures", "plain", "imports"))
        print(f"{tree.name:<8} {_cell(with_figures):>24} {_cell(plain):>24} {imports.wall_s:>8.2f}s "
              f"{plain.wall_s - imports.wall_s:>10.2f}s {with_figures.wall_s - plain.wall_s:>8.2f}s")


def _cell(m: Measured) -> str:
    return f"{m.wall_s:.2f} / {m.cpu_s:.2f} / {m.peak_mib:.0f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", type=Path, metavar="DIR", help="another ufmd source tree to time alongside")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each command at 1,000 samples (default 3)")
    parser.add_argument("--no-large", action="store_true", help="skip the 131,072-sample record")
    args = parser.parse_args()
    trees = ([Tree.of("before", args.before.resolve())] if args.before else []) + [Tree.of("after", HERE)]
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores, niceness {os.nice(0)}")
    with tempfile.TemporaryDirectory(prefix="ufmd-bench-identify-") as folder:
        bench_size(trees, SIZES[0], args.repeats, Path(folder))
        if not args.no_large:
            bench_size(trees, SIZES[1], 1, Path(folder))
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
