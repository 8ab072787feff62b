"""The layers of docs/architecture.md hold: import-linter checks the contracts written in
pyproject.toml ([tool.importlinter]) on the source tree, and, so that a contract cannot be kept
by mistake (a misspelt module, a source that matches nothing), each one is shown to break on a
copy of the tree with one import added that it forbids."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ufmd", "drivers", "hal_sim")
_LINT = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"

#: For each contract (by its name in pyproject.toml): a module of the copy, and a module that
#: contract forbids it, which it is made to import.
VIOLATIONS = {
    "The laws (PID, ARX, references, metrics, the supervisor's checks) import no machinery":
        ("ufmd.pid", "ufmd.loop"),
    "The control process (loop, real-time set-up, composition root) holds no bus and no Zenoh":
        ("ufmd.loop", "zenoh"),
    "The drivers and the simulated rig never import the bus, the daemon or Zenoh":
        ("drivers.serial_daq", "ufmd.daemon"),
    "The drivers and the simulated rig share only the wire protocol (ufmd.protocol), never each other":
        ("drivers.can_daq", "hal_sim.simhal"),
    "The offline tools (identification, tuning, the searches) use the laws, never the daemon, the loop or the bus":
        ("ufmd.ident.sweep", "ufmd.bus"),
    "The clients (ufmd gains, status, cmd, watch, dashboard, tune --apply) import nothing of the daemon's side":
        ("ufmd.client_commands", "ufmd.store"),
    "The command line, the daemon, its bus and the client commands never import the offline tools":
        ("ufmd.bus_process", "ufmd.tune.tuner"),
    "The wire protocols (COBS, CRC-16, messages, CAN ids, scaling, device facts) import nothing of the host side":
        ("ufmd.protocol.crc16", "ufmd.hal"),
    "The demo drives the daemon as a lab does, over its Zenoh interface: it never composes a daemon or its bus":
        ("ufmd.demo.steps", "ufmd.daemon"),
}


def contract_names() -> list[str]:
    with open(REPO / "pyproject.toml", "rb") as f:
        return [c["name"] for c in tomllib.load(f)["tool"]["importlinter"]["contracts"]]


def lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    """import-linter on the packages under `root`, with the contracts of `root`/pyproject.toml.

    `root` is first on the path, so a copy is analysed instead of the installed tree; wide
    columns keep each contract's name and verdict on one line of the report."""
    env = {**os.environ, "PYTHONPATH": str(root), "COLUMNS": "400"}
    return subprocess.run(
        [sys.executable, "-c", _LINT, "--no-cache", "--config", str(root / "pyproject.toml")],
        cwd=root, env=env, capture_output=True, text=True, timeout=120,
    )


def test_the_layer_contracts_are_kept():
    result = lint_imports(REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"Contracts: {len(contract_names())} kept, 0 broken." in result.stdout


def test_every_contract_has_a_violation_that_proves_it_breaks():
    assert sorted(VIOLATIONS) == sorted(contract_names())


def test_each_contract_breaks_on_an_import_it_forbids(tmp_path):
    for package in PACKAGES:
        shutil.copytree(REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path)
    for module, imported in VIOLATIONS.values():
        with open(tmp_path / (module.replace(".", "/") + ".py"), "a", encoding="utf-8") as f:
            f.write(f"\nimport {imported}  # a deliberate violation (tests/test_layers.py)\n")

    result = lint_imports(tmp_path)

    report = result.stdout + result.stderr
    assert result.returncode == 1, report
    assert f"Contracts: 0 kept, {len(VIOLATIONS)} broken." in report
    for name, (module, imported) in VIOLATIONS.items():
        assert f"{name} BROKEN" in report
        assert f"{module} -> {imported} (l." in report
