"""The control process carries nothing it does not need: `ufmd run` and the client commands
never load the offline tools (numba, matplotlib, scipy.signal, scipy.stats, ufmd.ident,
ufmd.tune); the control process holds no Zenoh (its bus runs in a process of its own); the
drivers and the simulated rig never import Zenoh. Checked on what the processes really load:
their sys.modules in a subprocess, and the shared libraries a running daemon has mapped."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from daemon_process import REPO, free_port, running_daemon
from ufmd.pid import PidGains

OFFLINE = ("numba", "llvmlite", "matplotlib", "scipy.signal", "scipy.stats", "ufmd.ident", "ufmd.tune", "ufmd.report")
OFFLINE_LIBRARIES = ("llvmlite", "numba", "matplotlib", "scipy/signal", "scipy/stats")


def modules_after(code: str) -> set[str]:
    """The modules a fresh interpreter has loaded once `code` has run."""
    script = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert result.returncode == 0, result.stderr
    return set(json.loads(result.stdout.strip().splitlines()[-1]))


def loaded(modules: set[str], names: tuple[str, ...]) -> list[str]:
    return sorted(m for m in modules if any(m == n or m.startswith(n + ".") for n in names))


def test_a_real_time_run_with_its_bus_loads_no_offline_tool_and_no_zenoh(tmp_path):
    modules = modules_after(
        "from ufmd.cli import main\n"
        f"code = main(['run', '--sim', '--autostart', '--duration', '0.5', '--listen', 'tcp/127.0.0.1:{free_port()}',"
        f" '--state-dir', {str(tmp_path)!r}])\n"
        "assert code == 0, code"
    )
    assert loaded(modules, OFFLINE + ("zenoh",)) == []
    assert "ufmd.loop" in modules and "hal_sim.simhal" in modules  # it did run


def test_the_bus_process_loads_no_offline_tool_even_when_it_predicts():
    modules = modules_after(
        "import ufmd.bus_process\n"
        "from ufmd.config import Config\n"
        "from ufmd.pid import PidGains\n"
        "from ufmd.predict import TripPredictor\n"
        "assert TripPredictor(Config())(PidGains(100.0, 0.0, 0.0)).warning"
    )
    assert loaded(modules, OFFLINE) == []
    assert "zenoh" in modules


def test_client_commands_load_no_offline_tool_and_no_completion():
    modules = modules_after(
        "from ufmd.cli import main\n"
        f"main(['status', '--connect', 'tcp/127.0.0.1:{free_port()}', '--timeout', '0.2'])"
    )
    assert loaded(modules, OFFLINE + ("argcomplete",)) == []


def test_drivers_and_the_simulated_rig_import_no_zenoh_and_no_daemon():
    modules = modules_after(
        "import drivers.serial_daq, drivers.can_daq, hal_sim.simhal, hal_sim.serial_device, hal_sim.can_device"
    )
    assert loaded(modules, ("zenoh", "ufmd.daemon", "ufmd.bus", "ufmd.config") + OFFLINE) == []


def test_identify_without_figures_loads_neither_matplotlib_nor_scipy_signal(tmp_path):
    """Their imports were most of a 1,000-sample identification's wall time."""
    modules = modules_after(
        "import numpy as np\n"
        "from ufmd.arx import PAPER_FPA2\n"
        "from ufmd.cli import main\n"
        "u = np.sign(np.sin(np.arange(600) / 7.0))\n"
        f"np.savetxt({str(tmp_path / 'run.csv')!r}, np.column_stack([u, PAPER_FPA2.simulate(u)]), delimiter=',',"
        " header='u_volts,y_rad', comments='')\n"
        f"code = main(['identify', {str(tmp_path / 'run.csv')!r}, '--ts', '0.01', '--orders', '2-3', '--no-progress',"
        f" '--out', {str(tmp_path / 'out')!r}])\n"
        "assert code == 0, code"
    )
    assert loaded(modules, ("matplotlib", "scipy.signal", "scipy.stats", "numba")) == []
    assert "ufmd.ident.sweep" in modules  # it did run


def mapped_libraries(pid: int) -> set[str]:
    return {line.split()[-1] for line in Path(f"/proc/{pid}/maps").read_text().splitlines() if ".so" in line}


def test_the_running_daemon_maps_no_offline_library_and_its_control_process_no_zenoh(tmp_path):
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        client.set_gains(PidGains(5.0, 4.0, 0.6))  # a prediction ran
        control = daemon.proc.pid
        children = Path(f"/proc/{control}/task/{control}/children").read_text().split()
        assert len(children) == 1, children  # the bus process
        control_libs, bus_libs = mapped_libraries(control), mapped_libraries(int(children[0]))
    for libs in (control_libs, bus_libs):
        assert [lib for lib in libs if any(name in lib for name in OFFLINE_LIBRARIES)] == []
    assert [lib for lib in control_libs if "zenoh" in lib] == []
    assert any("zenoh" in lib for lib in bus_libs)


def test_the_bus_process_runs_blas_on_one_thread(tmp_path):
    """Each gain set's prediction makes a few tiny BLAS calls, after which OpenBLAS's pool
    spins its threads: with the pool, 10 gain sets a second cost the bus a core of the rig
    PC's two. OpenBLAS reads its thread count as numpy loads, so the daemon sets it at the spawn."""
    with running_daemon(tmp_path) as daemon, daemon.client() as client:
        client.set_gains(PidGains(5.0, 4.0, 0.6))
        control = daemon.proc.pid
        (bus,) = Path(f"/proc/{control}/task/{control}/children").read_text().split()
        environment = Path(f"/proc/{bus}/environ").read_bytes().split(b"\0")
    assert b"OPENBLAS_NUM_THREADS=1" in environment
