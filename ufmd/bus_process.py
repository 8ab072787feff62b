"""The bus process: `python -m ufmd.bus_process`, started by the daemon (ufmd.bus_link), never
by hand. It opens the Zenoh session, declares the daemon's keys, serves them (ufmd.bus) and
exits when the daemon says goodbye or its end of the link closes (the daemon is gone).

It runs in a process group of its own, which Ctrl-C at a terminal does not reach, and it ignores
SIGINT and SIGTERM (`systemctl stop` signals every process of the unit): the daemon, not this
process, decides when the bus goes (after the output is safe, with its last replies sent).
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import logging
import signal
import sys
import threading
from pathlib import Path

import zenoh

from ufmd import config as config_mod
from ufmd import local_access
from ufmd.bus import Bus
from ufmd.bus_config import BusConfig
from ufmd.link import Link, LinkClosed
from ufmd.pid import PidGains
from ufmd.excitation import ExperimentJudge
from ufmd.predict import PredictionWorker, TripPredictor
from ufmd.store import IoWorker, StateStore, io_error_text
from ufmd.telemetry import attach
from ufmd.zenoh_session import session_config, zenoh_error_text

log = logging.getLogger("ufmd.bus")

SETUP_TIMEOUT_S = 10.0
PR_SET_NAME = 15


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ufmd.bus_process", description=__doc__)
    parser.add_argument("--link-fd", type=int, required=True)
    parser.add_argument("--ring-fd", type=int, required=True)
    parser.add_argument("--ring-capacity", type=int, required=True)
    args = parser.parse_args(argv)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    ctypes.CDLL(None).prctl(PR_SET_NAME, b"ufmd-bus", 0, 0, 0)  # what ps, top and the journal call it
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    link = Link.from_fd(args.link_fd)
    setup = link.receive(SETUP_TIMEOUT_S)
    if setup is None or setup["kind"] != "setup":
        log.error("no setup from the daemon within %g s", SETUP_TIMEOUT_S)
        return 1
    try:
        return serve(link, setup, attach(args.ring_fd, args.ring_capacity))
    except LinkClosed:
        return 0


def serve(link: Link, setup: dict, ring) -> int:
    config = config_mod.from_data(setup["config"], setup["source"])
    bus_config = config.bus
    where = bus_config.zenoh_config or ", ".join(bus_config.listen)
    if bus_config.operator_socket:
        where += f"; operators: {bus_config.operator_endpoint}"
    try:
        session = open_session(bus_config)
    except ValueError as exc:  # an unreadable Zenoh file, or the operator socket's group
        link.send({"kind": "failed", "reason": f"{config.source}: {exc}"})
        return 1
    except Exception as exc:  # zenoh raises one exception type for every reason
        link.send({"kind": "failed", "reason": _session_failure(config.source, where, zenoh_error_text(exc))})
        return 1
    audit = _audit_writer(setup["state_dir"])
    predictions = PredictionWorker(TripPredictor(config)) if setup["predict"] else None
    configured = PidGains(**setup["configured_gains"]) if "configured_gains" in setup else None
    socket_users = (functools.partial(local_access.socket_users, bus_config.operator_socket)
                    if bus_config.operator_socket else None)
    bus = Bus(bus_config, session, link, ring, config.gain_bounds, setup["status"], audit, predictions,
              configured, setup.get("gains_origin", ""), socket_users, ExperimentJudge(config))
    if predictions is not None:
        predictions.on_done = bus.wake
    if audit is not None:
        audit.on_done = bus.wake
    try:
        for worker in (audit, predictions):
            if worker is not None:
                worker.start()
        bus.declare()
        if predictions is not None:
            predictions.submit(config.gains)  # the first run loads the simulated twin: do it now
        link.send({"kind": "ready", "where": where})
        while not bus.stopped:
            bus.step()
    except LinkClosed:
        pass
    finally:
        bus.close()
        close_session(session)
        for worker in (predictions, audit):
            if worker is not None:
                worker.close()
    return 0


def open_session(bus_config: BusConfig) -> zenoh.Session:
    """The daemon's session, with the operator socket (ufmd.local_access) when one is configured."""
    zenoh_config = session_config("peer", listen=bus_config.listen, config_file=bus_config.zenoh_config)
    if not bus_config.operator_socket:
        return zenoh.open(zenoh_config)
    local_access.add_operator_socket(zenoh_config, bus_config)
    session = zenoh.open(zenoh_config)
    try:
        local_access.grant_socket(bus_config)
    except ValueError:
        close_session(session)
        raise
    return session


def _audit_writer(state_dir: str) -> IoWorker | None:
    """The audit log's writer, once a torn last record (the last bus process was killed as it
    wrote) is cut off it and said."""
    if not state_dir:
        return None
    store = StateStore(Path(state_dir))
    try:
        found = store.cut_torn_audit()
    except OSError as exc:
        found = f"{store.audit_path}: its last record could not be checked: {io_error_text(exc)}"
    if found:
        log.warning("%s", found)
    return IoWorker(store)


def _session_failure(source: str, where: str, reason: str) -> str:
    if "Address already in use" in reason:
        setting = "" if source == "<defaults>" else f" ([bus] listen in {source})"
        return (f"{where} is already in use (another ufmd?): stop that daemon, or listen elsewhere with "
                f"--listen tcp/127.0.0.1:PORT{setting}")
    return f"{source}: [bus] cannot open the Zenoh session ({where}): {reason}"


def close_session(session: zenoh.Session, timeout_s: float = 5.0) -> None:
    """Close in a helper thread and wait a bounded time: a stuck close must not hang the exit."""
    closer = threading.Thread(target=session.close, name="ufmd-zenoh-close", daemon=True)
    closer.start()
    closer.join(timeout_s)
    if closer.is_alive():
        log.error("the Zenoh session did not close within %.0f s; exiting anyway", timeout_s)


if __name__ == "__main__":
    sys.exit(main())
