"""TLS with client certificates and the access-control list of systemd/zenoh-remote.json5,
checked with certificates made for the test: operators set gains, viewers only read, a
plain-TCP client cannot talk to the TLS endpoint, and on the rig PC loopback TCP only reads
while the operator socket operates."""

from __future__ import annotations

import json

import pytest

from certs import CertificateAuthority
from daemon_process import REPO, free_port, running_daemon, wait_for
from ufmd.client import AccessDenied, Client, ClientError
from ufmd.pid import PidGains


def client_config(folder, stem: str, tls_endpoint: str) -> str:
    path = folder / f"{stem}.json5"
    path.write_text(json.dumps({
        "mode": "client",
        "connect": {"endpoints": [tls_endpoint]},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(folder / "ca.crt"),
            "connect_private_key": str(folder / f"{stem}.key"),
            "connect_certificate": str(folder / f"{stem}.crt"),
            "enable_mtls": True,
        }}},
    }))
    return str(path)


@pytest.fixture
def tls_daemon(tmp_path):
    ca = CertificateAuthority(tmp_path)
    ca.issue("localhost", "server", server=True)
    ca.issue("operator", "operator", server=False)
    ca.issue("viewer", "viewer", server=False)
    tls = f"tls/localhost:{free_port()}"
    local = f"tcp/127.0.0.1:{free_port()}"
    example = (REPO / "systemd" / "zenoh-remote.json5").read_text()
    for old, new in (("/etc/ufmd/tls/", f"{tmp_path}/"), ("tls/0.0.0.0:7448", tls), ("tcp/127.0.0.1:7447", local)):
        assert old in example
        example = example.replace(old, new)
    zenoh_file = tmp_path / "zenoh-remote.json5"
    zenoh_file.write_text(example)
    daemon_toml = tmp_path / "ufmd.toml"
    daemon_toml.write_text(f'[bus]\nzenoh_config = "{zenoh_file}"\noperator_socket = "{tmp_path}/operator.sock"\n')
    with running_daemon(tmp_path, "--config", str(daemon_toml), endpoint=local) as daemon:
        yield daemon, tmp_path, tls


def test_an_operator_can_set_gains(tls_daemon):
    daemon, folder, tls = tls_daemon
    with Client(zenoh_config=client_config(folder, "operator", tls)) as operator:
        answer = operator.set_gains(PidGains(5.0, 4.0, 0.6), requester="operator")
        assert answer["ok"], answer
        assert operator.gains()["gains"] == {"kp": 5.0, "ki": 4.0, "kd": 0.6}


def test_a_viewer_reads_but_cannot_set_gains_or_command(tls_daemon):
    daemon, folder, tls = tls_daemon
    with Client(zenoh_config=client_config(folder, "viewer", tls), timeout_s=1.5) as viewer:
        before = viewer.gains()
        assert viewer.status()["state"] == "RUNNING"
        subscriber = viewer.subscribe_telemetry()
        batch = wait_for(subscriber.try_recv, 5.0, "telemetry for the viewer")
        assert viewer.decode_sample(batch)["n"] >= 1
        with pytest.raises(AccessDenied, match=r"this connection \(the endpoints of \S*viewer.json5\) may only read"):
            viewer.set_gains(PidGains(1.0, 1.0, 0.1))
        with pytest.raises(AccessDenied, match="may only read"):
            viewer.command("stop")
    with daemon.client() as local:
        assert local.gains()["gains"] == before["gains"]
        assert local.status()["state"] == "RUNNING"


def test_on_the_rig_pc_loopback_reads_and_the_operator_socket_operates(tls_daemon):
    daemon, folder, tls = tls_daemon
    with daemon.client() as local:
        assert local.status()["state"] == "RUNNING"
        with pytest.raises(AccessDenied, match=f"may only read .*--connect unixsock-stream/{folder}/operator.sock"):
            local.set_gains(PidGains(5.0, 4.0, 0.6))
    with Client(connect=(f"unixsock-stream/{folder}/operator.sock",)) as operator:
        assert operator.set_gains(PidGains(5.0, 4.0, 0.6), requester="operator")["ok"]
        assert operator.command("disarm")["ok"]


def test_a_plain_tcp_client_cannot_use_the_tls_endpoint(tls_daemon):
    daemon, folder, tls = tls_daemon
    plain = tls.replace("tls/", "tcp/")
    with pytest.raises(ClientError):
        with Client(connect=(plain,), timeout_s=1.5) as client:
            client.status()  # if a session opened at all, nothing answers on it
