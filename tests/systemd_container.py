"""Run the shipped unit, systemd/ufmd.service, under a real systemd in a throw-away container.

The container is booted by `systemd-container`, a tool of the development machines and CI that
is not part of this repository: the file named by $UFMD_SYSTEMD_CONTAINER, or else
`systemd-container` on PATH (.ci/run sets the variable where CI provides the tool), and
`unavailable()` says why tests must skip when it, root or systemd-nspawn is missing. The tool
boots systemd on a tmpfs root with this machine's /usr read-only, a loopback-only network and its
own /tmp, starts the given unit with the boot, runs a check script after a delay and returns its
output and exit status.

What install.sh would have put in place is bound in, read-only, at the paths the unit names:

| in the container | from |
|---|---|
| /opt/ufmd/venv | a venv of /usr/bin/python3.X (in /usr, so in the container) whose .pth puts the two below on sys.path, and a `bin/ufmd` script |
| /opt/ufmd/src | this checkout |
| /opt/ufmd/site-packages | the running interpreter's site-packages (the dependencies; its .pth files are not run) |
| /etc/ufmd/ (read-write) | the configurations given (ufmd.toml is the one the unit reads) and the Zenoh files below |
| /etc/sysusers.d/ufmd.conf | systemd/ufmd.sysusers: systemd-sysusers.service makes the user at boot, before the unit |
| /etc/tmpfiles.d/ufmd.conf | systemd/ufmd.tmpfiles: systemd-tmpfiles-setup.service makes /run/ufmd at boot |

Two things differ from the rig, both in the container, not in the unit:
- systemd-networkd-wait-online.service is masked (an empty unit file): with loopback only it
  would hold network-online.target, and so the unit's start, for its 2 min timeout.
- systemd-nspawn's seccomp filter refuses mlock()/mlockall() to a container without
  CAP_IPC_LOCK, which the tool does not grant. Zenoh's shared-memory transport mlocks a
  segment as its session opens, so `CONTAINER_CONFIG_EDITS` turns it off (a Zenoh file for
  the daemon, /etc/ufmd/zenoh.json5, and one for the clients, `CLIENT_OPTIONS`), and sets
  `[rt] lock_memory = false`, which the daemon would otherwise report as not obtained.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The environment variable that names the systemd-container tool (else it is looked up on PATH).
TOOL_VARIABLE = "UFMD_SYSTEMD_CONTAINER"
UNIT = REPO / "systemd" / "ufmd.service"
SIM_CONFIG = REPO / "systemd" / "ufmd-sim.toml"

#: The client inside the container, and the options that reach the daemon without shared memory.
UFMD = "/opt/ufmd/venv/bin/ufmd"
CLIENT_OPTIONS = "--zenoh-config /etc/ufmd/zenoh-client.json5"

_ENDPOINT = "tcp/127.0.0.1:7447"  # the container's own loopback
_NO_SHM = "transport: { shared_memory: { enabled: false } }"
_ZENOH_DAEMON = f'{{ listen: {{ endpoints: ["{_ENDPOINT}"] }}, {_NO_SHM} }}\n'
_ZENOH_CLIENT = f'{{ connect: {{ endpoints: ["{_ENDPOINT}"] }}, {_NO_SHM} }}\n'

#: Line edits of systemd/ufmd-sim.toml for the container (see the module's docstring).
CONTAINER_CONFIG_EDITS = {
    r'^zenoh_config = ""': 'zenoh_config = "/etc/ufmd/zenoh.json5"',
    r"^lock_memory = true": "lock_memory = false",
}


def _python() -> Path:
    """The system interpreter the container has: /usr/bin/python3.X of the running minor version,
    whose ABI the site-packages' compiled modules were built for."""
    return Path(f"/usr/bin/python{sys.version_info.major}.{sys.version_info.minor}")


def tool() -> Path | None:
    """The systemd-container tool: the file $UFMD_SYSTEMD_CONTAINER names, or the one on PATH."""
    named = os.environ.get(TOOL_VARIABLE)
    if named:
        return Path(named)
    found = shutil.which("systemd-container")
    return Path(found) if found else None


def unavailable() -> str | None:
    """Why the container cannot run here (a reason to skip), or None."""
    found = tool()
    if found is None:
        return (f"the systemd-container tool is not found: set {TOOL_VARIABLE} to it or put it on PATH"
                " (a tool of the development machines and CI, not part of this repository)")
    if not found.is_file():
        return f"{TOOL_VARIABLE}={found}: no such file"
    if os.geteuid() != 0:
        return "systemd-container needs root (systemd-nspawn)"
    if shutil.which("systemd-nspawn") is None:
        return "systemd-nspawn is missing (Debian: apt-get install systemd-container)"
    if not _python().exists():
        return f"{_python()} is missing: the container has this machine's /usr only"
    return None


def sim_config(edits: dict[str, str] | None = None, extra: str = "") -> str:
    """systemd/ufmd-sim.toml with CONTAINER_CONFIG_EDITS and `edits` (regex -> line) applied,
    then `extra` appended; each edit must match one line, so that a changed file fails here,
    not in the container."""
    text = SIM_CONFIG.read_text()
    for pattern, line in {**CONTAINER_CONFIG_EDITS, **(edits or {})}.items():
        text, count = re.subn(pattern + r".*$", line, text, flags=re.M)
        if count != 1:
            raise ValueError(f"{SIM_CONFIG}: {pattern!r} matches {count} lines, not 1")
    return text + extra


def _unreadable(site_packages: Path) -> list[Path]:
    """Bound paths the unit's user (User=ufmd, not root) could not read: a checkout or venv
    made under umask 077, say. The bound trees' own modes count, not their parents'."""
    needed = {REPO: 0o005, REPO / "ufmd": 0o005, REPO / "ufmd/cli.py": 0o004, site_packages: 0o005}  # o+rx, o+r
    return [path for path, bits in needed.items() if path.stat().st_mode & bits != bits]


def _venv(root: Path) -> Path:
    """A venv of the system python that runs this checkout with the running interpreter's packages."""
    venv = root / "venv"
    subprocess.run([str(_python()), "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    purelib = Path(subprocess.run(
        [str(venv / "bin/python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True, timeout=60,
    ).stdout.strip())
    (purelib / "ufmd-container.pth").write_text("/opt/ufmd/src\n/opt/ufmd/site-packages\n")
    script = venv / "bin/ufmd"
    script.write_text("#!/opt/ufmd/venv/bin/python\nimport sys\nfrom ufmd.cli import main\nsys.exit(main())\n")
    script.chmod(0o755)
    return venv


def run(check: str, config: str, after_s: float = 1.0, timeout_s: float = 90.0, **more_configs: str) -> tuple[int, str]:
    """Boot the container with the shipped unit and `config` as /etc/ufmd/ufmd.toml (and each of
    `more_configs` as /etc/ufmd/<name>.toml, for the check to copy over it); run the shell script
    `check` inside `after_s` seconds after the boot starts; its exit status and output (stdout
    and stderr; on a failed boot, the tool's message and the boot log's end)."""
    reason = unavailable()
    if reason:
        raise RuntimeError(reason)
    site_packages = Path(sysconfig.get_paths()["purelib"])
    if unreadable := _unreadable(site_packages):
        raise RuntimeError(f"not readable by other users, so not by the unit's User=ufmd: {', '.join(map(str, unreadable))}")
    with tempfile.TemporaryDirectory(prefix="ufmd-systemd-container-") as tmp:
        root = Path(tmp)
        venv = _venv(root)
        etc = root / "etc-ufmd"
        etc.mkdir(mode=0o755)
        etc.chmod(0o755)
        files = {"ufmd.toml": config, "zenoh.json5": _ZENOH_DAEMON, "zenoh-client.json5": _ZENOH_CLIENT,
                 **{f"{name}.toml": text for name, text in more_configs.items()}}
        for name, text in files.items():
            (etc / name).write_text(text)
            (etc / name).chmod(0o644)
        (root / "masked").write_text("")
        binds = {
            venv: "/opt/ufmd/venv",
            REPO: "/opt/ufmd/src",
            site_packages: "/opt/ufmd/site-packages",
            REPO / "systemd/ufmd.sysusers": "/etc/sysusers.d/ufmd.conf",
            REPO / "systemd/ufmd.tmpfiles": "/etc/tmpfiles.d/ufmd.conf",
            root / "masked": "/etc/systemd/system/systemd-networkd-wait-online.service",
        }
        command = [str(tool()), "--unit", str(UNIT), "--after", f"{after_s:g}", "--timeout", f"{timeout_s:.0f}"]
        for source, target in binds.items():
            command += ["--bind-ro", f"{source}:{target}"]
        command += ["--bind", f"{etc}:/etc/ufmd"]
        command += ["--", check]
        # A session of its own: on a timeout the tool and its systemd-nspawn are ended together
        # (SIGTERM powers the container off).
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            output, _ = proc.communicate(timeout=timeout_s + 30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                output, _ = proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                output, _ = proc.communicate()
            output += f"\nsystemd_container: killed after {timeout_s + 30:.0f} s"
        return proc.returncode, output
