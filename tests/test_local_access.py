"""Who may act locally ([bus] operator_socket, ufmd.local_access): the operating system decides.

A daemon on the simulated rig with an operator socket given to a group that exists nowhere on
the machine (a numeric gid; no user or group is made), and clients run as another user by
`setpriv`: outside the group they cannot open the socket, so cannot set gains or stop; inside
it they can; over TCP on loopback anyone may read and is refused a gains set with the reason."""

from __future__ import annotations

import functools
import grp
import json
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from daemon_process import REPO, DaemonProcess, free_port, running_daemon, wait_for
from ufmd.bus_config import BusConfig, Keys
from ufmd.client import AccessDenied
from ufmd.local_access import add_operator_socket, grant_socket
from ufmd.pid import PidGains

NOBODY = 65534
CLAIMED_USER = "mallory"  # what the clients run as nobody say they are (requester = $USER@host)
CLIENT_TIMEOUT_S = 60.0


def unused_gid() -> int:
    gid = 61000
    while True:
        try:
            grp.getgrgid(gid)
        except KeyError:
            return gid
        gid += 1


def as_nobody(groups: list[str], *args: str) -> subprocess.CompletedProcess:
    """`ufmd ARGS` as uid/gid 65534 with these supplementary groups (setpriv's options)."""
    return python_as_nobody(groups, "-m", "ufmd", *args)


def python_as_nobody(groups: list[str], *args: str) -> subprocess.CompletedProcess:
    command = ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", *groups, sys.executable, *args]
    env = {"PATH": os.environ["PATH"], "HOME": "/", "USER": CLAIMED_USER, "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run(command, capture_output=True, text=True, cwd=REPO, env=env, timeout=CLIENT_TIMEOUT_S)


@dataclass(frozen=True)
class Rig:
    daemon: DaemonProcess
    endpoint: str  # the operator socket's
    gid: int  # the operator group's
    state_dir: Path


def skip_unless_root() -> None:
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("running clients as another user needs root and setpriv")
    problem = _nobody_cannot_import_ufmd()
    if problem:
        pytest.skip(f"uid {NOBODY} cannot run this checkout's python and ufmd (a checkout or venv not readable "
                    f"by other users, e.g. under a 0700 folder): {problem}")


@functools.cache
def _nobody_cannot_import_ufmd() -> str:
    """Why a client run as uid 65534 could not start here ("" if it can)."""
    finished = python_as_nobody(["--clear-groups"], "-c", "import ufmd.client")
    return "" if finished.returncode == 0 else (finished.stderr.strip().splitlines() or ["exit status"])[-1]


@pytest.fixture
def operator_daemon(tmp_path):
    skip_unless_root()
    folder = tempfile.mkdtemp(prefix="ufmd-operator-")  # as systemd/ufmd.tmpfiles makes /run/ufmd
    gid = unused_gid()
    os.chown(folder, -1, gid)
    os.chmod(folder, 0o2750)
    socket_path = f"{folder}/operator.sock"
    toml = tmp_path / "ufmd.toml"
    toml.write_text(f'[bus]\noperator_socket = "{socket_path}"\noperator_group = "{gid}"\n')
    try:
        with running_daemon(tmp_path, "--config", str(toml), state_dir=tmp_path / "state") as daemon:
            yield Rig(daemon, f"unixsock-stream/{socket_path}", gid, tmp_path / "state")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def gains_set(endpoint: str) -> list[str]:
    return ["gains", "set", "--kp", "5", "--ki", "4", "--kd", "0.6", "--connect", endpoint, "--timeout", "10"]


def test_the_socket_belongs_to_the_operator_group(operator_daemon):
    daemon, endpoint, gid = operator_daemon.daemon, operator_daemon.endpoint, operator_daemon.gid
    mode = os.stat(endpoint.removeprefix("unixsock-stream/"))
    assert (mode.st_gid, mode.st_mode & 0o777) == (gid, 0o660)


def test_outside_the_group_no_gains_set_and_no_stop(operator_daemon):
    daemon, endpoint, gid = operator_daemon.daemon, operator_daemon.endpoint, operator_daemon.gid
    with daemon.client() as viewer:
        before = viewer.gains()["gains"]
    for args in (gains_set(endpoint), ["cmd", "stop", "--connect", endpoint]):
        refused = as_nobody(["--clear-groups"], *args)
        assert refused.returncode == 1, refused
        assert "permission denied: only members of the operator socket's group" in refused.stderr
    for args in (gains_set(daemon.endpoint), ["cmd", "stop", "--connect", daemon.endpoint, "--timeout", "10"]):
        refused = as_nobody(["--clear-groups"], *args)
        assert refused.returncode == 1, refused
        assert f"may only read (status, gains, telemetry); operators connect with --connect {endpoint}" in refused.stderr
    with daemon.client() as viewer:
        assert viewer.gains()["gains"] == before
        assert viewer.status()["state"] == "RUNNING"


def test_inside_the_group_gains_set_and_stop(operator_daemon):
    daemon, endpoint, gid = operator_daemon.daemon, operator_daemon.endpoint, operator_daemon.gid
    status = as_nobody([f"--groups={gid}"], "status", "--json", "--connect", endpoint)
    assert status.returncode == 0, status
    assert json.loads(status.stdout)["operator_endpoint"] == endpoint
    accepted = as_nobody([f"--groups={gid}"], *gains_set(endpoint))
    assert accepted.returncode == 0, accepted
    with daemon.client() as viewer:
        assert viewer.gains()["gains"] == {"kp": 5.0, "ki": 4.0, "kd": 0.6}
    records = [json.loads(line) for line in (operator_daemon.state_dir / "audit.jsonl").read_text().splitlines()]
    record = next(r for r in records if r["key"].endswith("/gains/set"))
    assert record["requester"].startswith(f"{CLAIMED_USER}@")  # claimed
    assert record["operator_socket_users"] == [pwd.getpwuid(NOBODY).pw_name]  # the kernel's word
    stopped = as_nobody([f"--groups={gid}"], "cmd", "stop", "--connect", endpoint)
    assert stopped.returncode == 0, stopped
    daemon.proc.wait(CLIENT_TIMEOUT_S)
    assert daemon.proc.returncode == 0


def test_a_viewer_on_loopback_reads_and_is_told_why_it_cannot_set(operator_daemon):
    daemon, endpoint, gid = operator_daemon.daemon, operator_daemon.endpoint, operator_daemon.gid
    with daemon.client(timeout_s=10.0) as viewer:
        assert viewer.status()["state"] == "RUNNING"
        subscriber = viewer.subscribe_telemetry()
        assert viewer.decode_sample(wait_for(subscriber.try_recv, 10.0, "telemetry for the viewer"))["n"] >= 1
        with pytest.raises(AccessDenied, match=f"may only read .*--connect {endpoint}"):
            viewer.set_gains(PidGains(5.0, 4.0, 0.6))
        with pytest.raises(AccessDenied, match="may only read"):
            viewer.command("disarm")
        assert viewer.status()["state"] == "RUNNING"


def test_the_daemon_adds_its_access_control_unless_a_file_brings_one(tmp_path):
    bus = BusConfig(operator_socket="/run/ufmd/operator.sock")
    config = zenoh.Config()
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:7447"]')
    add_operator_socket(config, bus)
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447", bus.operator_endpoint]
    acl = json.loads(config.get_json("access_control"))
    operate = next(rule for rule in acl["rules"] if rule["id"] == "operate")
    keys = Keys(bus.key_prefix)
    assert operate["key_exprs"] == [keys.gains_set, keys.gains_reset, keys.commands]
    assert [(p["subjects"], p["rules"]) for p in acl["policies"]] == [
        (["operators"], ["read", "answer", "operate"]), (["viewers"], ["read", "answer"])]
    own = tmp_path / "own.json5"
    own.write_text('{ access_control: { enabled: true, default_permission: "allow" } }')
    config = zenoh.Config.from_file(str(own))
    add_operator_socket(config, bus)
    assert json.loads(config.get_json("access_control"))["default_permission"] == "allow"


def test_bad_operator_settings_are_refused_with_where():
    with pytest.raises(ValueError, match="operator_socket = 'run/ufmd.sock': expected an absolute path"):
        BusConfig(operator_socket="run/ufmd.sock")
    with pytest.raises(ValueError, match="operator_group = 'ops': needs operator_socket"):
        BusConfig(operator_group="ops")
    with pytest.raises(ValueError, match=r"\[bus\] operator_group = 'no-such-group-ufmd': no such group on this machine"):
        BusConfig(operator_socket="/run/ufmd/operator.sock", operator_group="no-such-group-ufmd").operator_gid()
    assert BusConfig(operator_socket="/run/ufmd/operator.sock", operator_group="4242").operator_gid() == 4242
    assert BusConfig().operator_gid() is None


def test_without_a_setgid_directory_the_socket_is_given_to_the_group(tmp_path):
    skip_unless_root()
    path = tmp_path / "operator.sock"
    gid = unused_gid()
    with socket.socket(socket.AF_UNIX) as listener:
        listener.bind(str(path))
        grant_socket(BusConfig(operator_socket=str(path), operator_group=str(gid)))
    assert (path.stat().st_gid, path.stat().st_mode & 0o777) == (gid, 0o660)


def test_a_socket_whose_group_the_daemon_cannot_set_is_refused_with_the_reason():
    skip_unless_root()
    folder = tempfile.mkdtemp(prefix="ufmd-operator-")
    os.chmod(folder, 0o777)
    grant = ("import socket, sys\n"
             "from ufmd.bus_config import BusConfig\n"
             "from ufmd.local_access import grant_socket\n"
             "socket.socket(socket.AF_UNIX).bind(sys.argv[1])\n"
             "grant_socket(BusConfig(operator_socket=sys.argv[1], operator_group=sys.argv[2]))\n")
    try:
        refused = python_as_nobody(["--clear-groups"], "-c", grant, f"{folder}/operator.sock", str(unused_gid()))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    assert refused.returncode == 1
    assert ("with mode 660: Operation not permitted (give its directory to that group with the setgid bit"
            in refused.stderr), refused.stderr


def test_an_unknown_group_ends_the_start_with_the_reason(tmp_path):
    toml = tmp_path / "ufmd.toml"
    toml.write_text(f'[bus]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
                    f'operator_socket = "{tmp_path}/operator.sock"\noperator_group = "no-such-group-ufmd"\n')
    ended = subprocess.run([sys.executable, "-m", "ufmd", "run", "--sim", "--config", str(toml), "--state-dir", ""],
                           capture_output=True, text=True, cwd=REPO, timeout=CLIENT_TIMEOUT_S)
    assert ended.returncode != 0
    assert f"{toml}: [bus] operator_group = 'no-such-group-ufmd': no such group" in ended.stderr, ended.stderr
